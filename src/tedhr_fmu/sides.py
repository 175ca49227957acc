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

from ._checks import all_finite
from ._jit import bare, call_c1, call_c2, jit
from .controllers.fc import fc_step_into
from .controllers.hc import hc_step_into
from .dynamics import RK4_WORK, plant_outputs, rk4_advance_into
from .kpis import kpi_add_into
from .references import REF_WORK, reference_sample_into
from .schedule import END, SAMPLE
from .sensors import sensors_measure_into
from .signals import PLANT_OUTPUTS, PLANT_SIDE, REFERENCE, SERIES, SERIES_SOURCES, STATE
from .wind import WIND_ALTITUDE, WIND_BACKWARDS, WIND_NEED_NOISE, WIND_OK, wind_sample_into

NEED_WIND_NOISE = WIND_NEED_NOISE
_NX, _N_OUT = STATE.size, PLANT_OUTPUTS.size
(_Y_P0, _Y_P1), (_Y_Q0, _Y_Q1), (_Y_U0, _Y_U1) = ((PLANT_SIDE[n].start, PLANT_SIDE[n].stop)
                                                 for n in ("p", "q", "u_applied"))
(_R_P0, _R_P1), (_R_Q0, _R_Q1) = ((REFERENCE[n].start, REFERENCE[n].stop) for n in ("p_r", "q_r"))
NEED_SENSOR_NOISE = 4
__all__ = ["plant_side_into", "control_side_hc_into", "control_side_fc_into", "measure_and_reference_into",
           "fly_into", "fly_scratch", "series_row_into",
           "NEED_WIND_NOISE", "CORE_HC", "CORE_FC", "EXTERNAL", "SIDE_FAILED",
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
def measure_and_reference_into(t: float, xs: np.ndarray, s_noise: np.ndarray, s_k: np.ndarray, noisy: bool,
                               shape: np.ndarray, coef: np.ndarray, times: np.ndarray, angles: np.ndarray,
                               rates: np.ndarray, meas: np.ndarray, ref: np.ndarray, work: np.ndarray) -> int:
    """The control side without its controller: the measurement of ``xs`` into ``meas`` and the
    reference at t into ``ref`` (arguments as :func:`control_side_hc_into`); 0 or NEED_SENSOR_NOISE."""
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
    code = measure_and_reference_into(t, xs, s_noise, s_k, noisy, shape, coef, times, angles, rates, meas, ref, work)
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
    code = measure_and_reference_into(t, xs, s_noise, s_k, noisy, shape, coef, times, angles, rates, meas, ref, work)
    if code != 0:
        return code
    fc_step_into(meas, ref, K, consts, u)
    return 0


CORE_HC, CORE_FC, EXTERNAL = 0, 1, 2
"""Sides of :func:`fly_into`: the core plant with the core HC/HC+ or FC control side, or two
external sides given as C functions (``int advance(void *plant, double t0, double t1)``, ``int
step(void *control, double t)``; 0 or 1 is success, as FMI's OK and Warning)."""
SIDE_FAILED = 5
"""The code of :func:`fly_into` when an external side's C function reported a failure."""


@jit
def _advance(side: int, t0: float, t1: float, u: np.ndarray, y: np.ndarray, plant: tuple, ext: tuple,
             f_ext: np.ndarray, work: np.ndarray) -> int:
    """The plant side over [t0, t1]: its outputs into ``y`` (signals.PLANT_SIDE)."""
    if side == EXTERNAL:
        return 0 if call_c2(ext[0], ext[1], t0, t1) <= 1 else SIDE_FAILED
    x, consts, max_step, w_state, w_turb, w_noise, w_params = plant
    return plant_side_into(t0, t1, u, x, consts, max_step, f_ext, w_state, w_turb, w_noise, w_params, work,
                           y[_N_OUT:], y[:_N_OUT])


@jit
def _control(side: int, t: float, xs: np.ndarray, sample: np.ndarray, meas: np.ndarray, ref: np.ndarray,
             u: np.ndarray, sens_ref: tuple, hc: tuple, fc: tuple, ext: tuple, f_delta: np.ndarray,
             rwork: np.ndarray) -> int:
    """The control side at t on the delayed sample ``xs``: measurement, reference and u into their vectors."""
    if side == EXTERNAL:
        for i in range(_NX):
            sample[i] = xs[i]
        return 0 if call_c1(ext[2], ext[3], t) <= 1 else SIDE_FAILED
    s_noise, s_k, noisy, shape, coef, times, angles, rates = sens_ref
    if side == CORE_HC:
        return control_side_hc_into(t, xs, s_noise, s_k, noisy, shape, coef, times, angles, rates, hc[0], hc[1],
                                    hc[2], meas, ref, u, f_delta, rwork)
    return control_side_fc_into(t, xs, s_noise, s_k, noisy, shape, coef, times, angles, rates, fc[0], fc[1], meas,
                                ref, u, rwork)


@jit
def fly_into(ev: tuple, n: int, side: int, y: np.ndarray, sample: np.ndarray, meas: np.ndarray, ref: np.ndarray,
             u: np.ndarray, plant: tuple, sens_ref: tuple, hc: tuple, fc: tuple, ext: tuple, spin_max: float,
             rule: np.ndarray, acc: np.ndarray, record: bool, rec: np.ndarray, scratch: np.ndarray) -> tuple[int, int]:
    """A whole flight in one compiled call: the timeline of :func:`tedhr_fmu.timeline.fly` run on the
    flight's event table ``ev`` = (kind, k, t, advance, t0, t1, sampled) of
    :meth:`tedhr_fmu.schedule.Schedule.arrays` (n control steps). Per row: the plant side over
    [t0, t1] when ``advance`` (u held); SAMPLE k: the state kept as step k's delayed sample; CONTROL k
    at t: once the plant has applied the previous step's u over its period, its u_applied and
    kpis.kpi_add_into, then the control side on step k's sample (the initial state when not
    ``sampled``) and the series row into rec[k]; a non-finite u ends the flight (it never reaches the
    plant), so does a divergence (``rule``: kpis.divergence_rule); END: the last step's u_applied and KPIs.

    ``side``: CORE_HC / CORE_FC: the core sides, :func:`plant_side_into` on ``plant`` = (x, consts,
    max_step, w_state, w_turb, w_noise, w_params) and :func:`control_side_hc_into` /
    :func:`control_side_fc_into` on ``sens_ref`` = (s_noise, s_k, noisy, shape, coef, times, angles,
    rates) with ``hc`` = (state, gains, consts) / ``fc`` = (K, consts); y is computed at t = 0 from x.
    EXTERNAL: ``ext`` = (advance, plant, step, control) C functions and their arguments, which
    read ``sample`` and u and write ``y``, ``meas``, ``ref`` and u (y holds the outputs at t = 0).
    The noise blocks hold every row the flight may use (drawn in advance from the same PCG64 streams,
    in the same order). Returns (index of the last control step, code): code 0, or the code of a side
    (:func:`plant_side_into`, NEED_SENSOR_NOISE, SIDE_FAILED) at which the flight stopped.

    ``scratch``: :func:`fly_scratch` (n) zeros, the flight's working arrays. The flight runs on views
    of every array that numba does not reference-count (:func:`tedhr_fmu._jit.bare`): the arrays are
    the caller's, alive for the call, and the counts' atomic operations were most of a flight's time."""
    b = bare
    s = b(scratch)
    o = n * _NX
    bev = (b(ev[0]), b(ev[1]), b(ev[2]), b(ev[3]), b(ev[4]), b(ev[5]), b(ev[6]))
    bplant = (b(plant[0]), b(plant[1]), plant[2], b(plant[3]), b(plant[4]), b(plant[5]), b(plant[6]))
    bsens = (b(sens_ref[0]), b(sens_ref[1]), sens_ref[2], b(sens_ref[3]), b(sens_ref[4]), b(sens_ref[5]),
             b(sens_ref[6]), b(sens_ref[7]))
    return _fly(bev, n, side, b(y), b(sample), b(meas), b(ref), b(u), bplant, bsens, (b(hc[0]), b(hc[1]), b(hc[2])),
                (b(fc[0]), b(fc[1])), ext, spin_max, b(rule), b(acc), record, b(rec), s[:o].reshape((n, _NX)),
                s[o:o + 3], s[o + 3:o + 6], s[o + 6:o + 9], s[o + 9:o + 13], s[o + 13:o + 13 + RK4_WORK],
                s[o + 13 + RK4_WORK:o + 13 + RK4_WORK + REF_WORK])


FLY_SCRATCH = 13 + RK4_WORK + REF_WORK
"""Floats of :func:`fly_into`'s scratch besides n rows of the state."""


def fly_scratch(n: int) -> np.ndarray:
    """The zeros :func:`fly_into` works in for a flight of ``n`` control steps."""
    return np.zeros(n * _NX + FLY_SCRATCH)


@jit
def _fly(ev: tuple, n: int, side: int, y: np.ndarray, sample: np.ndarray, meas: np.ndarray, ref: np.ndarray,
         u: np.ndarray, plant: tuple, sens_ref: tuple, hc: tuple, fc: tuple, ext: tuple, spin_max: float,
         rule: np.ndarray, acc: np.ndarray, record: bool, rec: np.ndarray, buf: np.ndarray, f_ext: np.ndarray,
         f_delta: np.ndarray, p_k: np.ndarray, q_k: np.ndarray, work: np.ndarray, rwork: np.ndarray) -> tuple[int, int]:
    """:func:`fly_into` on bare arrays, with its working arrays (f_ext and f_delta zeros)."""
    ev_kind, ev_k, ev_t, ev_advance, ev_t0, ev_t1, ev_sampled = ev
    # p_k, q_k: the state at t_k, kept for the KPIs until the plant has applied u
    if side != EXTERNAL:
        x = plant[0]
        wind = y[_N_OUT:]
        code = wind_sample_into(plant[3], plant[4], plant[5], plant[6], 0.0, x[0:3], x[3:6], wind)
        if code != WIND_OK:
            return -1, code
        plant_outputs(x, u, wind[0:3], wind[3], plant[1], y[:_N_OUT])
    x_init = y[0:_NX].copy()
    last = -1
    t_last = 0.0
    pending = False  # the KPIs of step `last` wait for the input the plant applied
    for e in range(len(ev_kind)):
        if ev_advance[e]:
            code = _advance(side, ev_t0[e], ev_t1[e], u, y, plant, ext, f_ext, work)
            if code != 0:
                return last, code
        kind, k = ev_kind[e], ev_k[e]
        if kind == SAMPLE:
            buf[k] = y[0:_NX]
            continue
        if pending:
            pending = False
            if _applied(acc, t_last, p_k, q_k, y, ref, u, spin_max, rule, record, rec, last):
                return last, 0
        if kind == END:
            return last, 0
        t_k = ev_t[e]
        code = _control(side, t_k, buf[k] if ev_sampled[e] else x_init, sample, meas, ref, u, sens_ref, hc, fc,
                        ext, f_delta, rwork)
        if code != 0:
            return last, code
        last, t_last = k, t_k
        if record:
            series_row_into(rec[k], t_k, y, meas, ref, u)
        p_k[:] = y[_Y_P0:_Y_P1]
        q_k[:] = y[_Y_Q0:_Y_Q1]
        if not all_finite(u):  # never handed to the plant; counted with u as applied
            kpi_add_into(acc, t_k, p_k, ref[_R_P0:_R_P1], q_k, ref[_R_Q0:_R_Q1], u, u, spin_max, rule)
            return last, 0
        pending = True
    return last, 0  # not reached: a flight's table ends with its END row


@jit
def _applied(acc: np.ndarray, t_k: float, p_k: np.ndarray, q_k: np.ndarray, y: np.ndarray, ref: np.ndarray,
             u: np.ndarray, spin_max: float, rule: np.ndarray, record: bool, rec: np.ndarray,
             k: int) -> bool:
    """Step k's input as the plant applied it (y's u_applied) into its row and the KPIs; True: diverged."""
    u_app = y[_Y_U0:_Y_U1]
    if record:
        for i in range(6):
            rec[k, _C_U_APPLIED + i] = u_app[i]
    return kpi_add_into(acc, t_k, p_k, ref[_R_P0:_R_P1], q_k, ref[_R_Q0:_R_Q1], u, u_app, spin_max, rule)


# where each recorded column comes from (signals.SERIES_SOURCES): (column, source, offset, size), the
# source 0 the plant side's outputs, 1 the measurement, 2 the reference; numba reads it as a constant
_ROW = tuple((SERIES[n].start, src, layout[n].start, layout[n].stop - layout[n].start)
             for src, (layout, names) in enumerate(SERIES_SOURCES) for n in names)
_C_T, _C_U, _C_U_APPLIED = SERIES["t"].start, SERIES["u"].start, SERIES["u_applied"].start


@jit
def series_row_into(r: np.ndarray, t: float, y: np.ndarray, meas: np.ndarray, ref: np.ndarray,
                    u: np.ndarray) -> None:
    """One row of the recorded series (:data:`tedhr_fmu.signals.SERIES`) at t_k: the plant side's
    outputs ``y`` (:data:`~tedhr_fmu.signals.PLANT_SIDE`), the measurement, the reference, the input
    commanded (the input applied is known once the plant has applied it)."""
    r[_C_T] = t
    for c, src, o, w in _ROW:
        a = y if src == 0 else meas if src == 1 else ref
        for i in range(w):
            r[c + i] = a[o + i]
    for i in range(6):
        r[_C_U + i] = u[i]
