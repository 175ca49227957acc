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
``A = (1 - |d_v|) A_l + |d_v| A_u``, ``d_v = d_w/|d_w| . z_B``; with ``aerodynamic_force`` off
(the paper's reading of scenario A, "without wind disturbances") there is no f_w at all.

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
from .rotations import quat_to_euler, quat_to_euler_into

NX = 13
_NO_FORCE = np.zeros(3)
P, V, Q, W = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13)

# Layout of the packed constants passed to the kernels.
_C_M, _C_G, _C_J, _C_JINV, _C_F, _C_MM = 0, 1, 2, 11, 20, 38
_C_AL, _C_AU, _C_LAW, _C_CD, _C_UMIN, _C_UMAX, _C_AERO = 56, 57, 58, 59, 60, 61, 62
_NC = 63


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
    c[_C_AERO] = 1.0 if vp.aerodynamic_force else 0.0
    c[_C_UMIN], c[_C_UMAX] = vp.u_min, vp.u_max
    return c


@jit
def saturate_into(u: np.ndarray, c: np.ndarray, out: np.ndarray) -> None:
    """Rotor saturation (eq:dyn's sat): out_i = u_i clipped to [spin_min^2, spin_max^2]."""
    lo, hi = c[_C_UMIN], c[_C_UMAX]
    for i in range(6):
        out[i] = min(hi, max(lo, u[i]))


@jit
def saturate(u: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Rotor saturation: u_i clipped to [spin_min^2, spin_max^2]."""
    out = np.empty(6)
    saturate_into(u, c, out)
    return out


@jit
def aero_force_into(x: np.ndarray, wind: np.ndarray, rho: float, c: np.ndarray, out: np.ndarray) -> None:
    """The world-frame wind force f_w (paper, VALIDATION; docs/design.md §3; module docstring) at
    state x into ``out`` (3,), without allocating; zero when the aerodynamic force is off."""
    if c[_C_AERO] == 0.0:
        out[0] = out[1] = out[2] = 0.0
        return
    d0, d1, d2 = wind[0] - x[3], wind[1] - x[4], wind[2] - x[5]
    n = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    if n == 0.0:
        out[0] = out[1] = out[2] = 0.0
        return
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    # z_B = third column of R(q)
    zx = 2.0 * (qx * qz + qw * qy)
    zy = 2.0 * (qy * qz - qw * qx)
    zz = 1.0 - 2.0 * (qx * qx + qy * qy)
    dv = abs((d0 * zx + d1 * zy + d2 * zz) / n)
    dv = min(1.0, dv)
    area = (1.0 - dv) * c[_C_AL] + dv * c[_C_AU]
    k = rho * area if c[_C_LAW] == 0.0 else 0.5 * rho * c[_C_CD] * area * n
    out[0] = k * d0
    out[1] = k * d1
    out[2] = k * d2


@jit
def aero_force(x: np.ndarray, wind: np.ndarray, rho: float, c: np.ndarray) -> np.ndarray:
    """World-frame wind force f_w (paper, VALIDATION; docs/design.md §3)."""
    f = np.empty(3)
    aero_force_into(x, wind, rho, c, f)
    return f


@jit
def _force_into(x: np.ndarray, wind: np.ndarray, rho: float, c: np.ndarray, f_ext: np.ndarray,
                out: np.ndarray) -> None:
    """f_w + f_ext into ``out``: the force the RK4 stages hold."""
    aero_force_into(x, wind, rho, c, out)
    for i in range(3):
        out[i] = out[i] + f_ext[i]


@jit
def rhs_into(x: np.ndarray, us: np.ndarray, fw: np.ndarray, c: np.ndarray, dx: np.ndarray) -> None:
    """State derivative of eq:dyn (eq:kin_rot, eq:dyn_trasl, eq:dyn_rot) into ``dx`` (13,) for a
    saturated input ``us`` and wind force ``fw``, without allocating."""
    m, g = c[_C_M], c[_C_G]
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    # body force F u and moment M u
    f0 = f1 = f2 = t0 = t1 = t2 = 0.0
    for k in range(6):
        f0 += c[_C_F + k] * us[k]
        t0 += c[_C_MM + k] * us[k]
    for k in range(6):
        f1 += c[_C_F + 6 + k] * us[k]
        t1 += c[_C_MM + 6 + k] * us[k]
    for k in range(6):
        f2 += c[_C_F + 12 + k] * us[k]
        t2 += c[_C_MM + 12 + k] * us[k]
    # R(q) (rotations.quat_to_rotm)
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    fwz = r20 * f0 + r21 * f1 + r22 * f2 + fw[2] - m * g
    if x[2] <= 0.0 and x[5] <= 0.0 and fwz <= 0.0:
        for i in range(13):
            dx[i] = 0.0  # resting on the ground: the contact force cancels everything
        return
    dx[0], dx[1], dx[2] = x[3], x[4], x[5]
    dx[3] = (r00 * f0 + r01 * f1 + r02 * f2 + fw[0]) / m
    dx[4] = (r10 * f0 + r11 * f1 + r12 * f2 + fw[1]) / m
    dx[5] = (r20 * f0 + r21 * f1 + r22 * f2 + fw[2]) / m - g
    wx, wy, wz = x[10], x[11], x[12]
    dx[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    dx[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    dx[8] = 0.5 * (qw * wy - qx * wz + qz * wx)
    dx[9] = 0.5 * (qw * wz + qx * wy - qy * wx)
    J = _C_J
    Jw0 = c[J] * wx + c[J + 1] * wy + c[J + 2] * wz
    Jw1 = c[J + 3] * wx + c[J + 4] * wy + c[J + 5] * wz
    Jw2 = c[J + 6] * wx + c[J + 7] * wy + c[J + 8] * wz
    e0 = t0 - (wy * Jw2 - wz * Jw1)
    e1 = t1 - (wz * Jw0 - wx * Jw2)
    e2 = t2 - (wx * Jw1 - wy * Jw0)
    Ji = _C_JINV
    dx[10] = c[Ji] * e0 + c[Ji + 1] * e1 + c[Ji + 2] * e2
    dx[11] = c[Ji + 3] * e0 + c[Ji + 4] * e1 + c[Ji + 5] * e2
    dx[12] = c[Ji + 6] * e0 + c[Ji + 7] * e1 + c[Ji + 8] * e2


@jit
def rhs(x: np.ndarray, us: np.ndarray, fw: np.ndarray, c: np.ndarray) -> np.ndarray:
    """State derivative of eq:dyn for a saturated input ``us`` and wind force ``fw``."""
    dx = np.empty(13)
    rhs_into(x, us, fw, c, dx)
    return dx


RK4_WORK = 6 * NX + 3 + 6
"""Size of the scratch array of :func:`rk4_advance_into`."""


@jit
def _stage(y, a, k, wind, rho, c, f_ext, fw, us, ys, k_out) -> None:
    """One RK4 stage: k_out = f(y + a k) with the force at that state (ys, fw: scratch)."""
    for i in range(NX):
        ys[i] = y[i] + a * k[i]
    _force_into(ys, wind, rho, c, f_ext, fw)
    rhs_into(ys, us, fw, c, k_out)


@jit
def rk4_advance_into(x: np.ndarray, u: np.ndarray, wind: np.ndarray, rho: float, dt: float,
                     max_step: float, c: np.ndarray, f_ext: np.ndarray, y: np.ndarray, work: np.ndarray) -> None:
    """``x`` advanced by ``dt`` into ``y`` (13,; may be ``x`` itself) with u, wind, rho and an external
    world force f_ext held, without allocating: classical RK4 on eq:dyn (rhs_into) with the input
    saturated once (eq:dyn's sat), equal steps no longer than max_step, the quaternion renormalised
    and the inelastic touchdown after every step (module docstring). ``work``: RK4_WORK floats."""
    for i in range(NX):
        y[i] = x[i]
    if dt <= 0.0:
        return
    n = int(math.ceil(dt / max_step - 1e-9))
    if n < 1:
        n = 1
    h = dt / n
    k1 = work[0:NX]
    k2 = work[NX:2 * NX]
    k3 = work[2 * NX:3 * NX]
    k4 = work[3 * NX:4 * NX]
    ys = work[4 * NX:5 * NX]
    fw = work[6 * NX:6 * NX + 3]
    us = work[6 * NX + 3:6 * NX + 9]
    saturate_into(u, c, us)
    h2 = 0.5 * h
    h6 = h / 6.0
    for _ in range(n):
        _force_into(y, wind, rho, c, f_ext, fw)
        rhs_into(y, us, fw, c, k1)
        _stage(y, h2, k1, wind, rho, c, f_ext, fw, us, ys, k2)
        _stage(y, h2, k2, wind, rho, c, f_ext, fw, us, ys, k3)
        _stage(y, h, k3, wind, rho, c, f_ext, fw, us, ys, k4)
        for i in range(NX):
            y[i] = y[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        nq = math.sqrt(y[6] ** 2 + y[7] ** 2 + y[8] ** 2 + y[9] ** 2)
        for i in range(6, 10):
            y[i] /= nq
        if y[2] < 0.0:  # inelastic touchdown, no slip
            y[2] = 0.0
            for i in range(3, 6):
                y[i] = 0.0
            for i in range(10, 13):
                y[i] = 0.0


@jit
def rk4_advance(x: np.ndarray, u: np.ndarray, wind: np.ndarray, rho: float, dt: float,
                max_step: float, c: np.ndarray, f_ext: np.ndarray) -> np.ndarray:
    """Advance ``x`` by ``dt`` with u, wind, rho and an external world force f_ext held (a new array)."""
    y = np.empty(NX)
    rk4_advance_into(x, u, wind, rho, dt, max_step, c, f_ext, y, np.empty(RK4_WORK))
    return y


PLANT_OUTPUTS = ("p", "v", "q", "omega", "euler", "f_aero", "u_applied")
"""The names and order of :func:`plant_outputs` (3 + 3 + 4 + 3 + 3 + 3 + 6 = 25 values)."""


@jit
def plant_outputs(x: np.ndarray, u: np.ndarray, wind: np.ndarray, rho: float, c: np.ndarray,
                  out: np.ndarray) -> None:
    """The plant's outputs (docs/design.md §9) into ``out`` (25,), in one call: the state x
    [p, v, q, omega], its ZYX Euler angles, the aerodynamic force at x for the given wind and
    rho (eq:dyn's f_a) and the saturated input u_sat (eq:sat)."""
    for i in range(13):
        out[i] = x[i]
    quat_to_euler_into(x[6:10], out[13:16])
    aero_force_into(x, wind, rho, c, out[16:19])
    saturate_into(u, c, out[19:25])


_IO_U, _IO_WIND, _IO_RHO, _IO_OUT = 0, 6, 9, 10
"""Offsets in the plant FMU's input/output vector of :func:`plant_io_step` (signals.INPUT + signals.WIND,
then signals.PLANT_OUTPUTS): asserted against the signal layouts by the plant slave."""


@jit
def plant_io_step(x: np.ndarray, io: np.ndarray, dt: float, max_step: float, c: np.ndarray, f_ext: np.ndarray,
                  work: np.ndarray) -> bool:
    """One plant FMU doStep in one compiled call: ``x`` advanced in place by ``dt`` (:func:`rk4_advance_into`)
    with the inputs ``io`` holds as [u (6), wind (3), rho] held, then :func:`plant_outputs` at the new state
    into ``io[10:35]``. Returns True when every output is finite. Bit for bit :meth:`Plant.advance_checked`
    then :meth:`Plant.outputs` (the same kernels; in place, RK4 copies x first)."""
    u, wind, rho, out = io[_IO_U:_IO_U + 6], io[_IO_WIND:_IO_WIND + 3], io[_IO_RHO], io[_IO_OUT:_IO_OUT + 25]
    rk4_advance_into(x, u, wind, rho, dt, max_step, c, f_ext, x, work)
    plant_outputs(x, u, wind, rho, c, out)
    return all_finite(out)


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
        self._work = np.empty(RK4_WORK)  # RK4 stages, reused by every advance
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
        y = np.empty(NX)
        rk4_advance_into(self.x, u, wind, float(rho), float(dt), self.max_step, self.consts, f_ext, y, self._work)
        self.x = y
        return y

    def advance_checked(self, dt: float, u: np.ndarray, wind: np.ndarray, rho: float) -> None:
        """:meth:`advance` for an adapter that has already checked u, wind (float arrays of 6 and 3
        finite values), rho >= 0 and dt >= 0 (the plant FMU checks them when they are set)."""
        y = np.empty(NX)
        rk4_advance_into(self.x, u, wind, rho, dt, self.max_step, self.consts, _NO_FORCE, y, self._work)
        self.x = y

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
