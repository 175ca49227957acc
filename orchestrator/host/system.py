"""The closed loop of FMUs: :class:`FmuSystem` instantiates each FMU once and serves many flights.

It runs the timeline of the in-process loop (:mod:`tedhr_fmu.timeline`): control steps at
t_k = k / rate with u held, plant (and wind) communication points at every control instant and at
every delayed sampling instant t_k - t_f, so the controller's sample at t_k is the plant output at
exactly t_k - t_f. FMI adds no physics: with the same seeds the trajectories equal the in-process
loop's (tests/test_master.py). Its wiring comes from the SSP (:mod:`tedhr_fmu.fmus.ssp`): the
SystemStructure.ssd that ``tedhr export-ssp`` writes for the same FMUs (or a given package) says which
input each output feeds, and the system checks that it realises every connection of it.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Callable

from tedhr_fmu.references import SCHEDULES
from tedhr_fmu.scenarios import Scenario
from tedhr_fmu.timeline import FlightResult, fly

from .builds import ensure_fmus
from .fmu import Fmu
from .program import ENV, StageFailed, kernel
from .sides import FmuControlSide, FmuPlantSide


class FmuSystem:
    """The closed loop of FMUs for one controller; ``fly`` may be called many times."""

    def __init__(self, controller: str, fmu_dir: Path | None = None, ssp: Path | None = None,
                 external=None) -> None:
        """``external``: an object with the core controller interface (e.g. a
        :class:`~tedhr_fmu.orchestrator.host.hil_client.HilController` driving a ``tedhr bridge --mode hil``)
        that replaces the controller FMU; it gets the same measurement and reference."""
        from tedhr_fmu.fmus import ssp as sspmod
        self.external = external
        d = ensure_fmus(fmu_dir)
        self.controller = controller
        # The wiring is the SSP's (fmus/ssp.py): the exported package if given, else the SystemStructure.ssd
        # that `tedhr export-ssp` writes for these FMUs. The master names the outputs it reads; the SSD says
        # which inputs they feed, and every connection of the SSD must be one the master realises.
        # (The FMUs are always those of fmu_dir; the master applies the scenario's parameters, not the SSP's.)
        ssd = sspmod.read_ssd(ssp) if ssp is not None else sspmod.system_structure(controller, d)
        sspmod.check_system(ssd, controller)
        wiring = sspmod.Wiring.of(ssd)
        ctrl_model = sspmod.model_of("controller", controller)
        self.plant = Fmu(d / "TedhrPlant.fmu", "plant")
        self.wind = Fmu(d / "TedhrWind.fmu", "wind")
        self.ref = Fmu(d / "TedhrReference.fmu", "reference")
        self.sens = Fmu(d / "TedhrSensors.fmu", "sensors")
        self.ctrl = Fmu(d / f"{ctrl_model}.fmu", "controller")
        self.plant_side = FmuPlantSide(self.plant, self.wind, wiring, None)
        self.control_side = FmuControlSide(self.sens, self.ref, self.ctrl, wiring, self.plant_side.u_in, external)
        if external is None:
            self.plant_side.fused_u = self.control_side.u
        wiring.check_complete()
        lp, lw = self.plant_side.links
        ls, lr, lc = self.control_side.links
        self.links = {"plant": lp, "wind": lw, "sensors": ls, "reference": lr, "controller": lc}
        lib, why = kernel(d)
        self.kernel = "C" if lib is not None else f"Python ({why})"
        if lib is None and not why.startswith(ENV):
            # a warning, shown once per process for the same reason (Python's default filter)
            warnings.warn(f"the co-simulation stages run in Python, about 1.3 times slower ({why})", RuntimeWarning,
                          stacklevel=2)

    def close(self) -> None:
        for f in (self.plant, self.wind, self.ref, self.sens, self.ctrl):
            f.close()

    def _start(self, sc: Scenario) -> None:
        ref = sc.reference
        ini = sc.initial
        self.control_side.rate = sc.timing.rate
        self.plant.start({**sc.vehicle.to_dict(), "max_step": sc.timing.max_step, "p_start": ini.p,
                          "v_start": ini.v, "q_start": ini.q, "omega_start": ini.omega})
        self.wind.start({**sc.wind.to_dict(), "p": ini.p, "v": ini.v})  # first sample at the start state
        self.ref.start({"scenario": list(SCHEDULES).index(ref.attitude), "radius": ref.radius,
                        "height": ref.height, "period": ref.period, "t_takeoff": ref.t_takeoff})
        self.sens.start(sc.sensors.to_dict())
        self.ctrl.start({**sc.vehicle.to_dict(), "rate": sc.timing.rate, **sc.gains(self.controller).to_dict()})

    def fly(self, sc: Scenario, progress: Callable[[float], None] | None = None, record: bool = True,
            compiled: bool | None = None) -> FlightResult:
        """One flight. ``compiled``: the timeline in one compiled call over the sides' C functions
        (:func:`tedhr_fmu.compiled_flight.fly_external`; the default where it can: the C kernel, numba,
        the controller FMU, no progress callback), or on the timeline's driver (False); the same
        results bit for bit."""
        from fmpy.fmi1 import FMICallException
        can = self.can_compile and progress is None
        if compiled and not can:
            raise ValueError("a compiled FMU flight needs the C kernel, numba (TEDHR_JIT unset) and the controller "
                             "FMU, and no progress callback; use compiled=False for this one")
        for f in (self.plant, self.wind, self.ref, self.sens, self.ctrl):
            f.messages.clear()
        try:
            self._start(sc)
            t = sc.timing
            if can if compiled is None else compiled:
                return self._fly_compiled(sc, record)
            return fly(self.plant_side, self.control_side, t.rate, t.delay, t.duration, sc.vehicle.spin_max,
                       sc.kpi, record, progress)
        except (FMICallException, StageFailed) as exc:
            log = "; ".join(m for f in (self.plant, self.wind, self.ref, self.sens, self.ctrl) for m in f.messages)
            raise RuntimeError(f"an FMU reported an error ({exc}): {log}") from None

    @property
    def can_compile(self) -> bool:
        """True when a flight can run as one compiled call over the sides' C functions."""
        from tedhr_fmu._jit import ENABLED
        ps, cs = self.plant_side.stages, self.control_side.stages
        return ENABLED and self.external is None and ps.function is not None and cs.function is not None

    def _fly_compiled(self, sc: Scenario, record: bool) -> FlightResult:
        from tedhr_fmu.compiled_flight import fly_external
        ps, cs = self.plant_side, self.control_side
        y = ps.start()
        cs.start()
        t = sc.timing
        result = fly_external((ps.stages.function, ps.stages.context), (cs.stages.function, cs.stages.context),
                                 y, cs.sample_in, cs.meas, cs.r, cs.u, t.rate, t.delay, t.duration,
                                 sc.vehicle.spin_max, sc.kpi, record)
        if result is None:  # a side's C function failed: which stage, operation and call it says
            for stages in (ps.stages, cs.stages):
                st = stages.c.status
                if st > 1:
                    raise stages.failure(st)
            raise RuntimeError("a compiled FMU flight stopped on a failure no side reports")
        return result
