"""Frame conversions at the MAVLink boundary (the mavros convention).

Inside the project: world ENU (x East, y North, z Up), body FLU (x forward, y left, z up).
On the wire: world NED (x North, y East, z Down), body FRD (x forward, y right, z down).

- world vectors: ENU <-> NED swaps x and y and negates z (the map is its own inverse);
- body vectors: FLU <-> FRD negates y and z (a rotation of pi about x, its own inverse);
- attitude: R_NED^FRD = T R_ENU^FLU B with T = [[0,1,0],[1,0,0],[0,0,-1]] (pi about
  (e_x + e_y)/sqrt 2) and B = diag(1, -1, -1); as quaternions (scalar first, Hamilton)
  q_ned = q_T o q_enu o q_B with q_T = [0, 1/sqrt2, 1/sqrt2, 0], q_B = [0, 1, 0, 0];
- yaw: psi_NED = pi/2 - psi_ENU (heading from North, clockwise).

Geodetic positions (GLOBAL_POSITION_INT, HOME_POSITION, mission items) use a local
tangent-plane projection about home on the WGS-84 ellipsoid, with the local radii of
curvature at the home latitude phi0 and height h0:

    M = a (1 - e^2) / (1 - e^2 sin^2 phi0)^(3/2)    (meridional)
    N = a / (1 - e^2 sin^2 phi0)^(1/2)              (prime vertical)
    lat = lat0 + north / (M + h0),   lon = lon0 + east / ((N + h0) cos phi0),   alt = alt0 + up

(a = 6378137 m, e^2 = 6.69437999014e-3). Against the exact geodetic <-> ENU conversion
(pymap3d, tests/test_bridge.py) the horizontal error is second order in the distance d:
below 1 mm within 100 m of home, under the GLOBAL_POSITION_INT resolution (1e-7 deg ~
1.1 cm), and 9 cm at 1 km East (a parallel curves away from the tangent plane's East axis,
d^2 tan(phi0) / 2N); the altitude is the height above the ellipsoid at home's height, which
differs from the tangent plane's up by d^2 / 2R (0.8 mm at 100 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from tedhr_fmu._jit import jit
from tedhr_fmu.rotations import quat_conj, quat_mul, quat_mul_into, quat_to_euler

_S = math.sqrt(0.5)
Q_ENU_TO_NED = np.array([0.0, _S, _S, 0.0])
Q_FLU_TO_FRD = np.array([0.0, 1.0, 0.0, 0.0])
WGS84_A = 6378137.0                 # semi-major axis [m]
WGS84_E2 = 6.69437999014e-3          # first eccentricity squared


def local_radii(lat_deg: float, h: float = 0.0) -> tuple[float, float]:
    """(M + h, N + h): meridional and prime-vertical radii of curvature [m] at a latitude and height."""
    s2 = math.sin(math.radians(lat_deg)) ** 2
    w = math.sqrt(1.0 - WGS84_E2 * s2)
    return WGS84_A * (1.0 - WGS84_E2) / w ** 3 + h, WGS84_A / w + h


def enu_to_ned(v) -> np.ndarray:
    """World vector ENU -> NED (and NED -> ENU: the map is an involution)."""
    v = np.asarray(v, dtype=float)
    return np.array([v[1], v[0], -v[2]])


ned_to_enu = enu_to_ned


def flu_to_frd(v) -> np.ndarray:
    """Body vector FLU -> FRD (and back)."""
    v = np.asarray(v, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


frd_to_flu = flu_to_frd


_Q_NED_TO_ENU = quat_conj(Q_ENU_TO_NED)  # the inverses, once (the HIL lockstep converts every step)
_Q_FRD_TO_FLU = quat_conj(Q_FLU_TO_FRD)


def quat_enu_to_ned(q) -> np.ndarray:
    """Attitude q (FLU body -> ENU world) to q (FRD body -> NED world), scalar first."""
    q = quat_mul(quat_mul(Q_ENU_TO_NED, np.asarray(q, dtype=float)), Q_FLU_TO_FRD)
    return q if q[0] >= 0.0 else -q


WIRE_STATE = 17
"""Floats of :func:`wire_state_into`'s ``out``: p, v NED (3 each), q FRD -> NED (4), omega FRD (3), and 4 of
its own work."""


@jit
def wire_state_into(p: np.ndarray, v: np.ndarray, q: np.ndarray, omega: np.ndarray, out: np.ndarray) -> None:
    """The state as the wire carries it, in one compiled call (the HIL lockstep converts it every step):
    out[0:3] = enu_to_ned(p), out[3:6] = enu_to_ned(v), out[6:10] = quat_enu_to_ned(q),
    out[10:13] = flu_to_frd(omega), out[13:17] work. The same operations in the same order as those
    functions (quat_mul_into is what quat_mul runs), so the same values bit for bit."""
    out[0], out[1], out[2] = p[1], p[0], -p[2]
    out[3], out[4], out[5] = v[1], v[0], -v[2]
    work = out[13:17]
    quat_mul_into(Q_ENU_TO_NED, q, work)
    quat_mul_into(work, Q_FLU_TO_FRD, out[6:10])
    if not out[6] >= 0.0:  # as quat_enu_to_ned: the scalar part made >= 0
        for i in range(6, 10):
            out[i] = -out[i]
    out[10], out[11], out[12] = omega[0], -omega[1], -omega[2]


def quat_ned_to_enu(q) -> np.ndarray:
    """Attitude q (FRD -> NED) to q (FLU -> ENU), scalar first, eta >= 0."""
    q = quat_mul(quat_mul(_Q_NED_TO_ENU, np.asarray(q, dtype=float)), _Q_FRD_TO_FLU)
    return q if q[0] >= 0.0 else -q


@jit
def state_from_wire_into(n: float, e: float, d: float, vn: float, ve: float, vd: float, q0: float, q1: float,
                         q2: float, q3: float, nq: float, wx: float, wy: float, wz: float, x: np.ndarray,
                         work: np.ndarray) -> None:
    """The state x (13,) = [p, v ENU, q FLU -> ENU, omega FLU] of a state received on the wire: NED position
    and velocity, the FRD -> NED quaternion divided by its norm ``nq``, FRD body rates; in one compiled call
    (the HIL bridge converts one every step). The operations of ned_to_enu, quat_ned_to_enu of (q / nq) and
    frd_to_flu in their order, so the same values bit for bit; ``work`` (8,)."""
    x[0], x[1], x[2] = e, n, -d
    x[3], x[4], x[5] = ve, vn, -vd
    qn, tmp = work[0:4], work[4:8]
    qn[0], qn[1], qn[2], qn[3] = q0 / nq, q1 / nq, q2 / nq, q3 / nq
    quat_mul_into(_Q_NED_TO_ENU, qn, tmp)
    quat_mul_into(tmp, _Q_FRD_TO_FLU, x[6:10])
    if not x[6] >= 0.0:  # as quat_ned_to_enu: the scalar part made >= 0
        for i in range(6, 10):
            x[i] = -x[i]
    x[10], x[11], x[12] = wx, -wy, -wz


def euler_ned(q_enu) -> np.ndarray:
    """ZYX Euler angles [roll, pitch, yaw] of the NED/FRD attitude (what ATTITUDE carries)."""
    return quat_to_euler(quat_enu_to_ned(q_enu))


def yaw_enu_to_ned(psi: float) -> float:
    """ENU yaw (from East, counter-clockwise) -> NED yaw (from North, clockwise), in (-pi, pi]."""
    return wrap_pi(math.pi / 2.0 - psi)


yaw_ned_to_enu = yaw_enu_to_ned


def wrap_pi(a: float) -> float:
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


@dataclass(frozen=True)
class Home:
    """Geodetic origin of the local frames: latitude, longitude [deg], altitude AMSL [m]."""

    lat: float = 47.397742
    lon: float = 8.545594
    alt: float = 488.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat) and -89.0 <= self.lat <= 89.0):
            raise ValueError(f"home latitude {self.lat!r}; allowed [-89, 89] deg")
        if not (math.isfinite(self.lon) and -180.0 <= self.lon <= 180.0):
            raise ValueError(f"home longitude {self.lon!r}; allowed [-180, 180] deg")
        if not (math.isfinite(self.alt) and -500.0 <= self.alt <= 9000.0):
            raise ValueError(f"home altitude {self.alt!r}; allowed [-500, 9000] m AMSL")

    @classmethod
    def parse(cls, text: str) -> "Home":
        """'LAT,LON,ALT' (deg, deg, m AMSL)."""
        parts = [p.strip() for p in text.split(",")]
        if len(parts) != 3:
            raise ValueError(f"--home {text!r}: expected LAT,LON,ALT")
        return cls(*(float(p) for p in parts))

    @cached_property
    def _radii(self) -> tuple[float, float, float]:
        """(M + h0, N + h0, cos phi0) of home, once (the HIL client converts a position every step)."""
        rm, rn = local_radii(self.lat, self.alt)
        return rm, rn, math.cos(math.radians(self.lat))

    def enu_to_geodetic(self, p_enu) -> tuple[float, float, float]:
        """(lat [deg], lon [deg], alt AMSL [m]) of a local ENU position."""
        e, n, u = (float(x) for x in p_enu)
        rm, rn, cos0 = self._radii
        lat = self.lat + math.degrees(n / rm)
        lon = self.lon + math.degrees(e / (rn * cos0))
        return lat, lon, self.alt + u

    def geodetic_to_enu(self, lat: float, lon: float, alt_amsl: float) -> np.ndarray:
        """Local ENU position of a geodetic point (inverse of :meth:`enu_to_geodetic`)."""
        rm, rn = local_radii(self.lat, self.alt)
        n = math.radians(lat - self.lat) * rm
        e = math.radians(lon - self.lon) * rn * math.cos(math.radians(self.lat))
        return np.array([e, n, alt_amsl - self.alt])


__all__ = ["enu_to_ned", "ned_to_enu", "flu_to_frd", "frd_to_flu", "quat_enu_to_ned", "quat_ned_to_enu",
           "euler_ned", "yaw_enu_to_ned", "yaw_ned_to_enu", "wrap_pi", "Home", "local_radii"]
