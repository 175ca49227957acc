"""Rigid-body dynamics of the TedHR (paper, eq:dyn) with saturation, aerodynamics and ground.

State ``x = [p (3), v (3), q (4), omega (3)]`` (13,): position and velocity in the world
frame W (ENU), unit quaternion body->world, body angular velocity.

    p' = v
    q' = 1/2 q o [0, omega]                                  (eq:kin_rot)
    m p'' = -m g e3 + R(q) F sat(u) + f_w                    (eq:dyn_trasl, plus wind force)
    J omega' = -omega x J omega + M sat(u)                   (eq:dyn_rot)

``sat`` clips every u_i to [spin_min^2, spin_max^2] = [0, 83.5^2] Hz^2. The wind force
is the paper's ``f_w = rho A d_w`` (docs/design.md §3) or, as an option, the quadratic
law ``0.5 rho C_d A |d_w| d_w``, with ``d_w`` = wind - v and
``A = (1 - |d_v|) A_l + |d_v| A_u``, ``d_v = d_w/|d_w| . z_B``.

Ground contact at z = 0: while the vehicle touches the ground, moves not upward and the
net vertical force presses it down, the ground holds it at rest (no slip, no rotation);
a touchdown (z < 0 after a step) is inelastic: z = 0, v = 0, omega = 0.

Integration: classical 4th-order Runge-Kutta with inputs held over the interval; any
interval is split into equal steps no longer than ``max_step`` (the orchestrator splits
control periods at the delayed sampling instants). The quaternion is renormalised after
every step.
"""

from __future__ import annotations

import math

import numpy as np

from ._checks import all_finite
from ._jit import jit
from .geometry import allocation
from .params import VehicleParams
from .rotations import quat_to_euler, quat_to_rotm

NX = 13
_NO_FORCE = np.zeros(3)
P, V, Q, W = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13)

# Layout of the packed constants passed to the kernels.
_C_M, _C_G, _C_J, _C_JINV, _C_F, _C_MM = 0, 1, 2, 11, 20, 38
_C_AL, _C_AU, _C_LAW, _C_CD, _C_UMIN, _C_UMAX = 56, 57, 58, 59, 60, 61
_NC = 62


def pack_constants(vp: VehicleParams) -> np.ndarray:
    """Vehicle constants as one float array for the JIT kernels."""
    al = allocation(vp)
    c = np.zeros(_NC)
    c[_C_M], c[_C_G] = vp.mass, vp.gravity
    c[_C_J:_C_J + 9] = vp.J.reshape(-1)
    c[_C_JINV:_C_JINV + 9] = np.linalg.inv(vp.J).reshape(-1)
    c[_C_F:_C_F + 18] = al.F.reshape(-1)
    c[_C_MM:_C_MM + 18] = al.M.reshape(-1)
    c[_C_AL], c[_C_AU] = vp.area_lateral, vp.area_upper
    c[_C_LAW] = 0.0 if vp.drag_law == "paper" else 1.0
    c[_C_CD] = vp.drag_coefficient
    c[_C_UMIN], c[_C_UMAX] = vp.u_min, vp.u_max
    return c


@jit
def saturate(u: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Rotor saturation: u_i clipped to [spin_min^2, spin_max^2]."""
    out = np.empty(6)
    lo, hi = c[_C_UMIN], c[_C_UMAX]
    for i in range(6):
        out[i] = min(hi, max(lo, u[i]))
    return out


@jit
def aero_force(x: np.ndarray, wind: np.ndarray, rho: float, c: np.ndarray) -> np.ndarray:
    """World-frame wind force f_w (paper, VALIDATION; docs/design.md §3)."""
    dw = np.empty(3)
    for i in range(3):
        dw[i] = wind[i] - x[3 + i]
    n = math.sqrt(dw[0] * dw[0] + dw[1] * dw[1] + dw[2] * dw[2])
    f = np.zeros(3)
    if n == 0.0:
        return f
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    # z_B = third column of R(q)
    zx = 2.0 * (qx * qz + qw * qy)
    zy = 2.0 * (qy * qz - qw * qx)
    zz = 1.0 - 2.0 * (qx * qx + qy * qy)
    dv = abs((dw[0] * zx + dw[1] * zy + dw[2] * zz) / n)
    dv = min(1.0, dv)
    area = (1.0 - dv) * c[_C_AL] + dv * c[_C_AU]
    k = rho * area if c[_C_LAW] == 0.0 else 0.5 * rho * c[_C_CD] * area * n
    for i in range(3):
        f[i] = k * dw[i]
    return f


@jit
def rhs(x: np.ndarray, us: np.ndarray, fw: np.ndarray, c: np.ndarray) -> np.ndarray:
    """State derivative of eq:dyn for a saturated input ``us`` and wind force ``fw``."""
    dx = np.zeros(13)
    m, g = c[_C_M], c[_C_G]
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    # body force F u and moment M u
    fb = np.zeros(3)
    tb = np.zeros(3)
    for r in range(3):
        sf = 0.0
        st = 0.0
        for k in range(6):
            sf += c[_C_F + 6 * r + k] * us[k]
            st += c[_C_MM + 6 * r + k] * us[k]
        fb[r] = sf
        tb[r] = st
    R = quat_to_rotm(x[6:10])
    fwz = R[2, 0] * fb[0] + R[2, 1] * fb[1] + R[2, 2] * fb[2] + fw[2] - m * g
    if x[2] <= 0.0 and x[5] <= 0.0 and fwz <= 0.0:
        return dx  # resting on the ground: the contact force cancels everything
    for i in range(3):
        dx[i] = x[3 + i]
        dx[3 + i] = (R[i, 0] * fb[0] + R[i, 1] * fb[1] + R[i, 2] * fb[2] + fw[i]) / m
    dx[5] -= g
    wx, wy, wz = x[10], x[11], x[12]
    dx[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    dx[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    dx[8] = 0.5 * (qw * wy - qx * wz + qz * wx)
    dx[9] = 0.5 * (qw * wz + qx * wy - qy * wx)
    J = c[_C_J:_C_J + 9]
    Jw0 = J[0] * wx + J[1] * wy + J[2] * wz
    Jw1 = J[3] * wx + J[4] * wy + J[5] * wz
    Jw2 = J[6] * wx + J[7] * wy + J[8] * wz
    t0 = tb[0] - (wy * Jw2 - wz * Jw1)
    t1 = tb[1] - (wz * Jw0 - wx * Jw2)
    t2 = tb[2] - (wx * Jw1 - wy * Jw0)
    Ji = c[_C_JINV:_C_JINV + 9]
    dx[10] = Ji[0] * t0 + Ji[1] * t1 + Ji[2] * t2
    dx[11] = Ji[3] * t0 + Ji[4] * t1 + Ji[5] * t2
    dx[12] = Ji[6] * t0 + Ji[7] * t1 + Ji[8] * t2
    return dx


@jit
def rk4_advance(x: np.ndarray, u: np.ndarray, wind: np.ndarray, rho: float, dt: float,
                max_step: float, c: np.ndarray, f_ext: np.ndarray) -> np.ndarray:
    """Advance ``x`` by ``dt`` with u, wind, rho and an external world force f_ext held."""
    if dt <= 0.0:
        return x.copy()
    n = int(math.ceil(dt / max_step - 1e-9))
    if n < 1:
        n = 1
    h = dt / n
    us = saturate(u, c)
    y = x.copy()
    for _ in range(n):
        k1 = rhs(y, us, aero_force(y, wind, rho, c) + f_ext, c)
        y2 = y + 0.5 * h * k1
        k2 = rhs(y2, us, aero_force(y2, wind, rho, c) + f_ext, c)
        y3 = y + 0.5 * h * k2
        k3 = rhs(y3, us, aero_force(y3, wind, rho, c) + f_ext, c)
        y4 = y + h * k3
        k4 = rhs(y4, us, aero_force(y4, wind, rho, c) + f_ext, c)
        y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        nq = math.sqrt(y[6] ** 2 + y[7] ** 2 + y[8] ** 2 + y[9] ** 2)
        for i in range(6, 10):
            y[i] /= nq
        if y[2] < 0.0:  # inelastic touchdown, no slip
            y[2] = 0.0
            for i in range(3, 6):
                y[i] = 0.0
            for i in range(10, 13):
                y[i] = 0.0
    return y


PLANT_OUTPUTS = ("p", "v", "q", "omega", "euler", "f_aero", "u_applied")
"""The names and order of :func:`plant_outputs` (3 + 3 + 4 + 3 + 3 + 3 + 6 = 25 values)."""


@jit
def plant_outputs(x: np.ndarray, u: np.ndarray, wind: np.ndarray, rho: float, c: np.ndarray,
                  out: np.ndarray) -> None:
    """The plant's outputs (docs/design.md §9) into ``out`` (25,), in one call: the state x
    [p, v, q, omega], its ZYX Euler angles, the aerodynamic force at x for the given wind and
    rho (eq:dyn's f_a) and the saturated input u_sat (eq:sat)."""
    out[0:13] = x
    out[13:16] = quat_to_euler(x[6:10])
    out[16:19] = aero_force(x, wind, rho, c)
    out[19:25] = saturate(u, c)


def initial_state(p=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0),
                  omega=(0.0, 0.0, 0.0)) -> np.ndarray:
    """A state vector; default parked at the origin, level, at rest (docs/design.md §6)."""
    x = np.concatenate([p, v, q, omega]).astype(float)
    if x.shape != (NX,) or not np.all(np.isfinite(x)):
        raise ValueError(f"initial state must be 13 finite numbers [p, v, q, omega], got {x.tolist()}")
    nq = np.linalg.norm(x[Q])
    if nq == 0:
        raise ValueError("initial quaternion is zero; give a unit quaternion [eta, eps1, eps2, eps3]")
    x[Q] /= nq
    return x


class Plant:
    """The simulated TedHR: holds the state and advances it under held inputs.

    ``advance(dt, u, wind, rho)`` may be called with any ``dt > 0``; consecutive calls
    with the same held inputs give the same result as one call over their sum up to the
    step-splitting (exactly the same when the pieces are multiples of ``max_step``).
    """

    def __init__(self, vehicle: VehicleParams | None = None, max_step: float = 0.005,
                 x0: np.ndarray | None = None) -> None:
        if not (max_step > 0 and math.isfinite(max_step)):
            raise ValueError(f"max_step = {max_step!r}; allowed a finite value > 0 [s]")
        self.vehicle = vehicle or VehicleParams()
        self.max_step = float(max_step)
        self.consts = pack_constants(self.vehicle)
        self._x0 = initial_state() if x0 is None else initial_state(x0[P], x0[V], x0[Q], x0[W])
        self.x = self._x0.copy()

    def reset(self, x0: np.ndarray | None = None) -> None:
        if x0 is not None:
            self._x0 = initial_state(x0[P], x0[V], x0[Q], x0[W])
        self.x = self._x0.copy()

    def advance(self, dt: float, u: np.ndarray, wind: np.ndarray | None = None, rho: float = 1.225,
                f_ext: np.ndarray | None = None) -> np.ndarray:
        """Advance by ``dt`` [s] with u [Hz^2] (unbounded; saturated here), wind [m/s], rho [kg/m^3]
        and an optional external disturbance force f_ext [N, world] (tests, fault injection)."""
        u = np.asarray(u, dtype=float)
        wind = _NO_FORCE if wind is None else np.asarray(wind, dtype=float)
        if u.shape != (6,) or not all_finite(u):
            raise ValueError(f"u must be 6 finite squared spin rates [Hz^2], got {u.tolist()}")
        if wind.shape != (3,) or not all_finite(wind):
            raise ValueError(f"wind must be 3 finite components [m/s], got {wind.tolist()}")
        if not (rho >= 0 and math.isfinite(rho)):
            raise ValueError(f"rho = {rho!r}; allowed a finite density >= 0 [kg/m^3]")
        if not (dt >= 0 and math.isfinite(dt)):
            raise ValueError(f"dt = {dt!r}; allowed a finite interval >= 0 [s]")
        f_ext = _NO_FORCE if f_ext is None else np.asarray(f_ext, dtype=float)
        if f_ext.shape != (3,) or not all_finite(f_ext):
            raise ValueError(f"f_ext must be 3 finite components [N], got {f_ext.tolist()}")
        self.x = rk4_advance(self.x, u, wind, float(rho), float(dt), self.max_step, self.consts, f_ext)
        return self.x

    def advance_checked(self, dt: float, u: np.ndarray, wind: np.ndarray, rho: float) -> None:
        """:meth:`advance` for an adapter that has already checked u, wind (float arrays of 6 and 3
        finite values), rho >= 0 and dt >= 0 (the plant FMU checks them when they are set)."""
        self.x = rk4_advance(self.x, u, wind, rho, dt, self.max_step, self.consts, _NO_FORCE)

    def outputs(self, u: np.ndarray, wind: np.ndarray, rho: float, out: np.ndarray) -> None:
        """All outputs into ``out`` (25,): see :func:`plant_outputs`."""
        plant_outputs(self.x, u, wind, rho, self.consts, out)

    # -- outputs (docs/design.md §9 names) --
    @property
    def p(self) -> np.ndarray:
        return self.x[P]

    @property
    def v(self) -> np.ndarray:
        return self.x[V]

    @property
    def q(self) -> np.ndarray:
        return self.x[Q]

    @property
    def omega(self) -> np.ndarray:
        return self.x[W]

    @property
    def euler(self) -> np.ndarray:
        return quat_to_euler(self.x[Q])

    def applied_input(self, u: np.ndarray) -> np.ndarray:
        return saturate(np.asarray(u, dtype=float), self.consts)

    def aero_force(self, wind: np.ndarray, rho: float) -> np.ndarray:
        return aero_force(self.x, np.asarray(wind, dtype=float), float(rho), self.consts)


def rhs_for_solver(vp: VehicleParams, u: np.ndarray, wind: np.ndarray | None = None, rho: float = 1.225):
    """``f(t, x)`` for scipy's solve_ivp with held inputs (reference solutions in tests/benchmarks)."""
    c = pack_constants(vp)
    us = saturate(np.asarray(u, dtype=float), c)
    wind = np.zeros(3) if wind is None else np.asarray(wind, dtype=float)

    def f(t: float, x: np.ndarray) -> np.ndarray:
        return rhs(x, us, aero_force(x, wind, rho, c), c)

    return f
