"""The plant side and the control side of a flight through the FMUs (the timeline's two sides).

Per plant interval [t, t'] (Gauss-Seidel)::

    wind.doStep(t_w, t - t_w)   with the plant's p, v at t   -> wind, rho at t
    plant.doStep(t, t' - t)     with u, wind, rho held       -> state at t'

and per control instant t_k: sensors (delayed state in, one noise draw), reference (outputs at t_k),
controller (u at t_k). The communication points are the rule's (:mod:`tedhr_fmu.schedule`:
``plant_exchange``, ``control_exchange``), given by the stages' side functions
(:class:`~tedhr_fmu.orchestrator.host.program.PlantStages`, ``ControlStages``). Each is one :class:`~tedhr_fmu.orchestrator.host.program.Stage`: its
fmi2SetReal/fmi2DoStep/fmi2GetReal calls and the copies between the FMUs' buffers run in one call of
the C kernel (``fmi2_program.c``), or in Python where it cannot be compiled, with the same results.
"""

from __future__ import annotations

import numpy as np

from tedhr_fmu.references import ref_sample_of
from tedhr_fmu.sensors import measurement_of
from tedhr_fmu.signals import INPUT, MEASUREMENT, PLANT_OUTPUTS, PLANT_SIDE, REFERENCE, STATE, WIND
from tedhr_fmu.timeline import StepsAhead

from .fmu import Fmu, indexed
from .program import ControlStages, PlantStages, copy, exchange, get, kernel


REF_OUTPUTS = list(REFERENCE.names)
REF_SIZES = [s.size for s in REFERENCE]


def names(pairs) -> list[str]:
    """Scalar variable names of (name, size) pairs: [("p", 3)] -> ["p[1]", "p[2]", "p[3]"]."""
    out: list[str] = []
    for name, n in pairs:
        out += indexed(name, n)
    return out


class FmuPlantSide:
    """The plant side (:class:`tedhr_fmu.timeline.PlantSide`) through the plant and wind FMUs.
    Per plant interval [t0, t1], one stage (Gauss-Seidel): wind.doStep(t_w, t0 - t_w) with the
    plant's p, v at t0, then plant.doStep(t0, t1 - t0) with u and the wind held (the first interval
    uses the wind's start values), and the outputs of both copied into :attr:`y`."""

    def __init__(self, plant: Fmu, wind: Fmu, wiring, fused_u: np.ndarray | None) -> None:
        state, wind_out = STATE.scalars(), WIND.scalars()
        plant_in = wiring.inputs("controller", INPUT.scalars(), "plant") + wiring.inputs("wind", wind_out, "plant")
        lp = plant.link(plant_in, PLANT_OUTPUTS.scalars())
        lw = wind.link(wiring.inputs("plant", state[0:6], "wind"), wind_out)
        self.links = lp, lw
        self.u_in = lp.ain[:6]
        self.fused_u = fused_u  # the controller's output buffer, copied to u_in inside its stage
        self.y = np.empty(PLANT_SIDE.size)
        n = PLANT_OUTPUTS.size
        out = [copy(lp.aout, self.y[:n]), copy(lw.aout, self.y[n:])]
        stage = plant.stage
        self.start_stage = stage([get(lp), get(lw)] + out)
        self.stages = PlantStages(
            stage([copy(lw.aout, lp.ain[6:]), exchange(lp, 1)] + out),  # slots: wind 0, plant 1
            stage([copy(lp.aout[0:6], lw.ain), exchange(lw, 0), copy(lw.aout, lp.ain[6:]), exchange(lp, 1)] + out),
            kernel(plant.path.parent)[0])

    @property
    def t_wind(self) -> float:
        """The wind FMU's time."""
        return self.stages.t_wind

    def start(self) -> np.ndarray:
        self.start_stage()
        self.stages.restart()
        return self.y

    def advance(self, t0: float, t1: float, u: np.ndarray) -> np.ndarray:
        if u is not self.fused_u:
            self.u_in[:] = u
        self.stages.advance(t0, t1)
        return self.y


class FmuControlSide:
    """The control side (:class:`tedhr_fmu.timeline.ControlSide`) through the sensors, reference
    and controller FMUs. Per control instant t_k, one stage: sensors.doStep with the delayed state
    (one noise draw), reference (its outputs at t_k; at the first instant its start outputs),
    controller.doStep, and u copied on to the plant's input. ``external``: an object with the core
    controller interface (a :class:`~tedhr_fmu.orchestrator.host.hil_client.HilController`) in place of the
    controller FMU, given the same measurement and reference. ``rate``: the control rate [Hz] of the
    next flight (its communication step is 1/rate)."""

    rate = 100.0

    def __init__(self, sens: Fmu, ref: Fmu, ctrl: Fmu, wiring, plant_u: np.ndarray, external=None) -> None:
        meas = MEASUREMENT.scalars()
        ref_out = REFERENCE.scalars()
        ctrl_in = wiring.inputs("sensors", meas, "controller") + wiring.inputs("reference", ref_out, "controller")
        ls = sens.link(wiring.inputs("plant", STATE.scalars(), "sensors"), meas)
        lr = ref.link([], ref_out)
        lc = ctrl.link(ctrl_in, INPUT.scalars())
        self.links = ls, lr, lc
        self.sample_in, self.meas, self.r, self.u = ls.ain, ls.aout, lr.aout, lc.aout
        self.external = external
        m, nr = len(meas), len(ref_out)
        to_ctrl = [copy(ls.aout, lc.ain[:m]), copy(lr.aout, lc.ain[m:m + nr]), exchange(lc, 2),
                   copy(lc.aout, plant_u)]
        if external is not None:  # the controller is outside: u comes back through Python
            to_ctrl = []
        stage = sens.stage
        self.stages = ControlStages(stage([exchange(ls, 0), get(lr)] + to_ctrl, slots=3),
                                    stage([exchange(ls, 0), exchange(lr, 1)] + to_ctrl, slots=3),
                                    kernel(sens.path.parent)[0])
        self._views = measurement_of(self.meas), ref_sample_of(self.r)
        # an external controller that takes a step's inputs ahead (submit/collect: the HIL client) gets
        # them when the timeline knows the sample (t_k - t_f) and works while the plant FMUs step to t_k
        self.pipelined = external is not None and StepsAhead.accepts(external)
        if self.pipelined:
            self.sampled = self._sampled
        self._ahead = StepsAhead(external)

    def start(self) -> None:
        self.stages.restart(1.0 / self.rate)
        self._ahead.clear()
        if self.external is not None:
            self.external.reset()

    def _sampled(self, k: int, t: float, sample: np.ndarray) -> None:
        """The timeline's announcement of step k's sample (every k in order, before its step): the
        sensors and reference FMUs step at t_k now (their communication points are those of t_k, in
        the same order), the controller gets the step, measurement and reference are kept for it."""
        self.sample_in[:] = sample
        self.stages.step(t)
        self._ahead.submit(t, self._views, self.meas, self.r)

    def step(self, t: float, sample: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.pipelined:
            return self._ahead.collect(t)
        self.sample_in[:] = sample
        self.stages.step(t)
        if self.external is None:
            return self.u, self.meas, self.r
        return np.asarray(self.external.step(t, *self._views), dtype=float), self.meas, self.r
