"""The two sides of the 100 Hz timeline as single compiled calls, for an in-process driver.

The closed loop alternates a plant side (advance the vehicle over [t0, t1) with u held and the
wind sampled at t0 and held) and a control side (at t_k: measure the delayed state sample,
sample the reference, step the controller). Each side here is one numba call on flat arrays
owned by the core objects (``WindField``, ``Plant``, ``Sensors``, ``Reference``, the
controllers; their ``kernel_args``/array attributes), so a driver pays one Python-to-compiled
transition per side and step, and nothing inside allocates. The results are those of the
objects' public methods bit for bit: the sides call the same kernels the methods call.

Plant side (:func:`plant_side_into`): the wind of the scenario (paper, sec:scenario: shear,
Dryden turbulence, gust; 1976 density), RK4 on eq:dyn with sat(u) (eq:dyn_trasl, eq:dyn_rot,
eq:kin_rot), then the plant outputs (state, Euler angles, f_a, u_sat).
Control side (:func:`control_side_hc_into`, :func:`control_side_fc_into`): the measurement with
the Table sim_params noise, the reference (eqn:trj:p, the attitude schedule and the flatness
relations of eq:diff_state), and the HC (eq:pref_direction ... eq:HC:input) or FC
(eq:diff_state, eq:diff_input, the inversion of eqn:model:ss:input) step.

Return codes: 0 done; NEED_WIND_NOISE / NEED_SENSOR_NOISE: a pre-drawn normal block is used up
and nothing was changed (refill it with ``WindField.turbulence.refill()`` or
``Sensors.refill()`` and call again: the PCG64 streams are consumed in the same order as by
the public methods); WIND_BACKWARDS, WIND_ALTITUDE: :func:`tedhr_fmu.wind.wind_sample_into`'s
errors (raise as ``WindField.sample`` does).
"""

from __future__ import annotations

import numpy as np

from ._jit import jit
from .controllers.fc import fc_step_into
from .controllers.hc import hc_step_into
from .dynamics import rk4_advance_into, plant_outputs
from .references import reference_sample_into
from .sensors import sensors_measure_into
from .wind import WIND_ALTITUDE, WIND_BACKWARDS, WIND_NEED_NOISE, WIND_OK, wind_sample_into

NEED_WIND_NOISE = WIND_NEED_NOISE
NEED_SENSOR_NOISE = 4
__all__ = ["plant_side_into", "control_side_hc_into", "control_side_fc_into", "NEED_WIND_NOISE",
           "NEED_SENSOR_NOISE", "WIND_BACKWARDS", "WIND_ALTITUDE", "WIND_OK"]


@jit
def plant_side_into(t0: float, t1: float, u: np.ndarray, x: np.ndarray, consts: np.ndarray, max_step: float,
                    f_ext: np.ndarray, w_state: np.ndarray, w_turb: np.ndarray, w_noise: np.ndarray,
                    w_params: np.ndarray, work: np.ndarray, wind: np.ndarray, out: np.ndarray) -> int:
    """Advance the state ``x`` (13,) in place from t0 to t1 under u (6,) and f_ext (3,) held, with the wind
    sampled once at t0 for x's position and velocity and held (``wind`` (4,) = [wind, rho] receives it),
    then the plant outputs at t1 into ``out`` (25,) (dynamics.PLANT_OUTPUTS order) for that wind.

    consts: dynamics.pack_constants; w_*: WindField's ``state``, ``turbulence.turb``,
    ``turbulence.noise``, ``packed``; work: dynamics.RK4_WORK floats. t1 = t0 advances nothing."""
    code = wind_sample_into(w_state, w_turb, w_noise, w_params, t0, x[0:3], x[3:6], wind)
    if code != WIND_OK:
        return code
    rk4_advance_into(x, u, wind[0:3], wind[3], t1 - t0, max_step, consts, f_ext, x, work)
    plant_outputs(x, u, wind[0:3], wind[3], consts, out)
    return WIND_OK


@jit
def _measure_and_reference(t: float, xs: np.ndarray, s_noise: np.ndarray, s_k: np.ndarray, noisy: bool,
                           shape: np.ndarray, coef: np.ndarray, times: np.ndarray, angles: np.ndarray,
                           rates: np.ndarray, meas: np.ndarray, ref: np.ndarray, work: np.ndarray) -> int:
    if sensors_measure_into(xs[0:3], xs[3:6], xs[6:10], xs[10:13], s_noise, s_k, noisy, meas) != 0:
        return NEED_SENSOR_NOISE
    reference_sample_into(t, shape, coef, times, angles, rates, ref, work)
    return 0


@jit
def control_side_hc_into(t: float, xs: np.ndarray, s_noise: np.ndarray, s_k: np.ndarray, noisy: bool,
                         shape: np.ndarray, coef: np.ndarray, times: np.ndarray, angles: np.ndarray,
                         rates: np.ndarray, state: np.ndarray, gains: np.ndarray, consts: np.ndarray,
                         meas: np.ndarray, ref: np.ndarray, u: np.ndarray, f_delta: np.ndarray,
                         work: np.ndarray) -> int:
    """At t_k = t: the measurement of the state sample ``xs`` (13,) into ``meas`` (16,) (Sensors' noise block
    ``s_noise``, row index ``s_k``, ``noisy`` = Sensors.params.enabled), the reference into ``ref`` (31,)
    (Reference.kernel_args()), the HC/HC+ step into ``u`` (6,) and ``f_delta`` (3,) (state, gains,
    consts: HierarchicalController.kernel_args()). work: references.REF_WORK floats."""
    code = _measure_and_reference(t, xs, s_noise, s_k, noisy, shape, coef, times, angles, rates, meas, ref, work)
    if code != 0:
        return code
    hc_step_into(meas, ref, state, gains, consts, u, f_delta)
    return 0


@jit
def control_side_fc_into(t: float, xs: np.ndarray, s_noise: np.ndarray, s_k: np.ndarray, noisy: bool,
                         shape: np.ndarray, coef: np.ndarray, times: np.ndarray, angles: np.ndarray,
                         rates: np.ndarray, K: np.ndarray, consts: np.ndarray, meas: np.ndarray,
                         ref: np.ndarray, u: np.ndarray, work: np.ndarray) -> int:
    """:func:`control_side_hc_into` with the FC step (K, consts: FlatnessController.kernel_args())."""
    code = _measure_and_reference(t, xs, s_noise, s_k, noisy, shape, coef, times, angles, rates, meas, ref, work)
    if code != 0:
        return code
    fc_step_into(meas, ref, K, consts, u)
    return 0
