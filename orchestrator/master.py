"""The fmpy co-simulation master: reference, sensors, controller, plant and wind FMUs in a loop.

It runs the same timeline as the in-process loop (:func:`tedhr_fmu.loop.event_schedule`):
control steps at t_k = k / rate with u held, plant (and wind) communication points at every
control instant and at every delayed sampling instant t_k - t_f, so the controller's sample
at t_k is the plant output at exactly t_k - t_f. Per plant interval [t, t'] (Gauss-Seidel):

    wind.doStep(t_w, t - t_w)   with the plant's p, v at t   -> wind, rho at t
    plant.doStep(t, t' - t)     with u, wind, rho held       -> state at t'

and per control instant t_k: sensors (delayed state in, one noise draw), reference (outputs
at t_k), controller (u at t_k). FMI adds no physics: with the same seeds the trajectories
equal the in-process loop's (tests/test_master.py).

A plant interval and a control instant are each one :class:`~tedhr_fmu.orchestrator.program.Stage`: their
fmi2SetReal/fmi2DoStep/fmi2GetReal calls and the copies between the FMUs' buffers run in one
call of the C kernel (``fmi2_program.c``), or in Python where it cannot be compiled, with the
same results.

An :class:`FmuSystem` instantiates each FMU once and serves many flights through fmi2Reset.
Its wiring comes from the SSP (:mod:`tedhr_fmu.fmus.ssp`): the SystemStructure.ssd that ``tedhr export-ssp``
writes for the same FMUs (or a given package) says which input each output feeds, and the
master checks that it realises every connection of it.
"""

from __future__ import annotations

import atexit
import ctypes
import json
import multiprocessing.util
import sys
import warnings
import zipfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

from tedhr_fmu.references import SCHEDULES, ref_sample_of
from tedhr_fmu.scenarios import Scenario
from tedhr_fmu.sensors import measurement_of
from tedhr_fmu.signals import INPUT, MEASUREMENT, PLANT_OUTPUTS, PLANT_SIDE, REFERENCE, STATE, WIND
from tedhr_fmu.timeline import FlightResult, StepsAhead, fly

from .program import ENV, ControlStages, Link, PlantStages, Stage, StageFailed, copy, exchange, get, kernel

MODELS = ("TedhrPlant", "TedhrWind", "TedhrReference", "TedhrSensors", "TedhrFC", "TedhrHC")


class FmuMissing(RuntimeError):
    pass


FMU_DIR_ENV = "TEDHR_FMU_DIR"
"""The folder of built FMUs used when none is given (default ``fmus/build``); unlike an explicit
``--fmu-dir`` it is (re)built when missing or stale, like the default one."""


def default_fmu_dir() -> Path:
    """``$TEDHR_FMU_DIR`` if set, else ``fmus/build`` of the installed package."""
    import os
    env = os.environ.get(FMU_DIR_ENV, "").strip()
    if env:
        return Path(env).expanduser().resolve()
    from tedhr_fmu import fmus
    return Path(fmus.__file__).resolve().parent / "build"


def is_current(fmu: Path) -> bool:
    """True when the FMU carries the same tedhr_fmu and fmus code as this process imports and its
    model description is the one that code declares (see :func:`fmu_problem`)."""
    return fmu_problem(fmu) is None


def _expected_variables(model: str) -> tuple:
    """(name, valueReference, causality, variability, type) of every variable the slave class of
    ``model`` in this process declares: what the FMU's modelDescription.xml must say."""
    if model not in _EXPECTED:
        from tedhr_fmu.fmus import slaves
        slave = getattr(slaves, model)(instance_name="check")
        _EXPECTED[model] = tuple((v.name, int(v.value_reference), v.causality.name, v.variability.name,
                                  type(v).__name__) for v in slave.vars.values())
    return _EXPECTED[model]


_EXPECTED: dict[str, tuple] = {}


def fmu_problem(fmu: Path) -> str | None:
    """None when ``fmu`` is fit to use, else what is wrong with it, in words.

    Checked before an FMU is used, besides the code hash of its manifest: a readable zip with
    only relative member paths, a modelDescription.xml whose model identifier is the file's
    model, whose GUID is the one the build wrote into the manifest and whose variables (names,
    valueReferences, causality, variability, type) are those the slave class declares (a
    description with swapped valueReferences would otherwise run, wrongly), and a binary for
    this platform."""
    from tedhr_fmu import fmus
    import tedhr_fmu
    from tedhr_fmu.fmus import native
    from tedhr_fmu.fmus.stamp import MANIFEST, package_hash
    from xml.etree import ElementTree as ET
    model = fmu.stem
    try:
        with zipfile.ZipFile(fmu) as z:
            names = z.namelist()
            bad = [n for n in names if n.startswith(("/", "\\")) or ".." in Path(n).parts or ":" in n.split("/")[0]]
            if bad:
                return f"{fmu.name} holds a file outside the FMU's folder ({bad[0]!r}): refused, not extracted"
            manifest = json.loads(z.read(f"resources/{MANIFEST}"))
            md = ET.fromstring(z.read("modelDescription.xml"))
            lib = f"binaries/{native.platform_folder()}/{model}.so"
            if lib not in names or z.getinfo(lib).file_size == 0:
                return f"{fmu.name} has no binary {lib} for this platform"
    except KeyError as e:
        return f"{fmu.name} lacks {e.args[0]}" if e.args else f"{fmu.name} is incomplete"
    except (OSError, zipfile.BadZipFile, ValueError) as e:
        return f"{fmu.name} is not a readable FMU ({e})"
    for m in (tedhr_fmu, fmus):
        if manifest.get("packages", {}).get(m.__name__, {}).get("hash") != package_hash(Path(m.__file__).parent):
            return f"{fmu.name} carries other {m.__name__} code than this installation (out of date)"
    cs = md.find("CoSimulation")
    ident = cs.get("modelIdentifier") if cs is not None else None
    if ident != model:
        return f"{fmu.name}: modelIdentifier {ident!r} in modelDescription.xml, expected {model!r}"
    if manifest.get("guid") != md.get("guid"):
        return (f"{fmu.name}: modelDescription.xml guid {md.get('guid')!r} is not the build's "
                f"{manifest.get('guid')!r} (the description was replaced or edited)")
    if model not in MODELS:
        return f"{fmu.name}: unknown model {model!r}; known: {', '.join(MODELS)}"
    got = []
    for sv in md.iter("ScalarVariable"):
        kind = next((c.tag for c in sv if c.tag in ("Real", "Integer", "Boolean", "String")), None)
        vr = sv.get("valueReference", "")
        got.append((sv.get("name"), int(vr) if vr.isdigit() else vr, sv.get("causality", "local"),
                    sv.get("variability", "continuous"), kind))
    want = _expected_variables(model)
    if tuple(got) != want:
        diff = next((f"{g} instead of {w}" for g, w in zip(got, want) if g != w),
                    f"{len(got)} variables instead of {len(want)}")
        return f"{fmu.name}: its model description does not match its code ({diff})"
    return None


def _problems(d: Path) -> dict[str, str]:
    """What is wrong with each model's FMU in ``d`` (:func:`fmu_problem`), the usable ones left out."""
    found = {m: f"{m}.fmu is missing" if not (d / f"{m}.fmu").is_file() else fmu_problem(d / f"{m}.fmu")
             for m in MODELS}
    return {m: p for m, p in found.items() if p}


def _why(problems: dict[str, str]) -> str:
    """The build notice's words for what is wrong (``problems``: :func:`_problems`)."""
    if len(problems) == len(MODELS) and all(p.endswith(" is missing") for p in problems.values()):
        return "building the FMUs (first use)"
    if any(p.endswith("(out of date)") for p in problems.values()):
        return "rebuilding the FMUs (the code changed)"
    if len(problems) == 1:
        return f"rebuilding the FMUs ({next(iter(problems.values()))})"
    return f"rebuilding the FMUs ({len(problems)} of them are missing or unusable)"


def _rebuild(d: Path) -> None:
    """Build the FMUs of ``d`` that are missing or unusable, under a file lock, through a temporary
    folder and atomic renames, so that concurrent processes (Dask workers on one machine) neither race
    nor see half a file.

    A build says so on stderr (unless :func:`~tedhr_fmu.orchestrator.progress.notices_quiet`): why
    (first use, the code changed, ...), one line per FMU as it is built with the seconds it took, and
    the total; nothing when another process built them meanwhile."""
    import fcntl
    import os
    import tempfile
    import time

    from tedhr_fmu.fmus.build import build_all

    from .progress import Progress, notices_quiet
    d.mkdir(parents=True, exist_ok=True)
    note = Progress("FMUs", quiet=notices_quiet(), delay=0.0)
    with open(d / ".build.lock", "w") as lock:
        waited = False
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            waited = True
            note.line(f"tedhr: waiting for another process that builds the FMUs in {d}")
            fcntl.flock(lock, fcntl.LOCK_EX)
        problems = _problems(d)
        if not problems:  # another process built them while we waited
            if waited:
                note.line(f"tedhr: the FMUs in {d} are built ({note.elapsed():.1f} s)")
            return
        todo = [m for m in MODELS if m in problems]
        note.total = len(todo)
        note.line(f"tedhr: {_why(problems)} in {d}")
        t0 = last = time.perf_counter()

        def built(path: Path) -> None:
            nonlocal last
            os.replace(path, d / Path(path).name)
            now, k = time.perf_counter(), todo.index(Path(path).stem) + 1
            note.line(f"  {Path(path).name} ({k}/{len(todo)}) ... {now - last:.1f} s")
            last = now
            note.count(k, f"{todo[k]}.fmu" if k < len(todo) else "")

        with tempfile.TemporaryDirectory(prefix=".build-", dir=d) as tmp:
            note.count(0, f"{todo[0]}.fmu")
            build_all(Path(tmp), names=todo, on_built=built)
        note.done(f"tedhr: {len(todo)} FMU(s) built in {time.perf_counter() - t0:.1f} s", bar=False)


def ensure_fmus(fmu_dir: Path | None) -> Path:
    """The folder of built FMUs: ``fmu_dir``, else :func:`default_fmu_dir`, which is (re)built
    (:func:`_rebuild`, with a notice on stderr) when FMUs are missing or stale."""
    explicit = fmu_dir is not None
    d = Path(fmu_dir) if explicit else default_fmu_dir()
    stale = _problems(d)
    if stale and not explicit:
        _rebuild(d)
        stale = _problems(d)
    if stale:
        raise FmuMissing(f"unusable FMU(s) in {d}: {'; '.join(stale.values())}; "
                         f"build them with `tedhr build-fmus --out {d}`")
    return d


def indexed(name: str, n: int) -> list[str]:
    return [name] if n == 1 else [f"{name}[{i + 1}]" for i in range(n)]


_UNZIP_PREFIX = "tedhr-fmu-"
_swept = False


def _unzip_dir() -> str:
    """A new folder to extract an FMU to, named after this process (``tedhr-fmu-<pid>-...``).
    :meth:`Fmu.close` deletes it; a process that was killed cannot, so the first call of every
    process deletes the folders of processes that no longer run (a killed campaign's workers)."""
    import os
    import shutil
    import tempfile
    global _swept
    if not _swept:
        _swept = True
        for d in Path(tempfile.gettempdir()).glob(_UNZIP_PREFIX + "*-*"):
            pid = d.name[len(_UNZIP_PREFIX):].split("-", 1)[0]
            if pid.isdigit() and not _alive(int(pid)):
                shutil.rmtree(d, ignore_errors=True)
    return tempfile.mkdtemp(prefix=f"{_UNZIP_PREFIX}{os.getpid()}-")


def _alive(pid: int) -> bool:
    import os
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


class Fmu:
    """One FMU instance through fmpy, with preallocated ctypes buffers for fast get/set."""

    def __init__(self, path: Path, instance: str) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        self.path = path
        self.md = read_model_description(str(path))
        self.unzip = extract(str(path), unzipdir=_unzip_dir())
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.messages: list[str] = []

        def logger(component, instance_name, status, category, message):
            if status >= 2:  # warnings and ok-level chatter are not kept
                self.messages.append(message.decode(errors="replace") if isinstance(message, bytes) else str(message))

        from fmpy.fmi1 import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                               fmi2CallbackLoggerTYPE)
        self._callbacks = fmi2CallbackFunctions()  # kept alive as long as the instance
        self._callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        import os
        cwd = os.getcwd()
        try:
            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip,
                                 modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=instance)
        except Exception as exc:  # noqa: BLE001 - e.g. OSError: a binary that is not a loadable library
            import shutil
            os.chdir(cwd)  # fmpy changed into the binaries folder and does not change back when loading fails
            shutil.rmtree(self.unzip, ignore_errors=True)
            raise FmuMissing(f"{path.name}: its binary cannot be loaded ({exc}); rebuild the FMUs with "
                             "`tedhr build-fmus`") from None
        import pythonfmu  # noqa: F401 - the installed one first: the FMU's bundled copy has no binaries
        path_before = set(sys.path)
        try:
            self.fmu.instantiate(loggingOn=True, callbacks=self._callbacks)
        except Exception as exc:  # fmpy raises a bare Exception; say which FMU and what it logged
            log = "; ".join(self.messages) or "no log message"
            raise FmuMissing(f"{path.name} failed to instantiate ({exc}): {log}; "
                             f"rebuild the FMUs with `tedhr build-fmus`") from None
        finally:
            # pythonfmu puts the FMU's resources folder (a copy of tedhr_fmu and fmus) on sys.path.
            # Its modules are imported by now; left there, the folder would shadow the installed
            # packages in processes spawned later (Dask workers inherit sys.path).
            sys.path[:] = [p for p in sys.path if p in path_before]
        self._fresh = True
        self.closed = False

    def vr(self, names: list[str]) -> "ctypes.Array":
        from fmpy.fmi2 import fmi2ValueReference
        try:
            refs = [self.vars[n].valueReference for n in names]
        except KeyError as e:
            raise FmuMissing(f"{self.path.name} has no variable {e.args[0]!r}: rebuild the FMUs") from None
        return (fmi2ValueReference * len(refs))(*refs)

    def link(self, inputs: list[str], outputs: list[str]) -> Link:
        return Link(self, inputs, outputs)

    def stage(self, ops: list, slots: int | None = None) -> Stage:
        """A :class:`~tedhr_fmu.orchestrator.program.Stage` run by the C kernel cached next to this FMU when it
        compiles, else in Python."""
        return Stage(ops, kernel(self.path.parent)[0], slots)

    def getter(self, names: list[str]) -> Callable[[], np.ndarray]:
        """``get()``: fmi2GetReal(names) as a new array."""
        ln = self.link([], names)
        stage, out = self.stage([get(ln)]), ln.aout

        def get_() -> np.ndarray:
            stage()
            return out.copy()
        return get_

    def exchanger(self, inputs: list[str], outputs: list[str]) -> Callable[..., np.ndarray]:
        """``exchange(t, h, a=None, b=None)``: one co-simulation step of this FMU in one Python call:
        the inputs set to ``a`` then ``b`` (no concatenation; None: as last time), fmi2DoStep(t, h),
        the outputs returned as a new array."""
        ln = self.link(inputs, outputs)
        stage, ain, aout = self.stage([exchange(ln, 0)]), ln.ain, ln.aout

        def exchange_(t: float, h: float, a: np.ndarray | None = None, b: np.ndarray | None = None) -> np.ndarray:
            if a is not None:
                if b is None:
                    ain[:] = a
                else:
                    k = len(a)
                    ain[:k] = a
                    ain[k:] = b
            stage(t, h)
            return aout.copy()
        return exchange_

    def function(self, name: str):
        """A bare ctypes function of the FMU, called without fmpy's per-call Python wrapper (its
        logging hook and status check: done by the callers here) and without argtypes, which halves
        the cost of a call: the callers pass exactly typed ctypes objects (c_void_p component,
        c_size_t counts, c_double times, arrays of fmi2ValueReference and fmi2Real)."""
        f = self.fmu.dll[name]  # a new function object: fmpy's configured one stays as it is
        f.argtypes = None
        f.restype = ctypes.c_int
        return f

    def start(self, params: dict, start_time: float = 0.0) -> None:
        """fmi2Reset (except the first time), set parameters, initialise at ``start_time``."""
        if self.closed:
            raise RuntimeError(f"{self.path.name} ({self.fmu.instanceName}) is closed: instantiate it again")
        if not self._fresh:
            self.fmu.reset()
        self._fresh = False
        self.fmu.setupExperiment(startTime=start_time)
        self.fmu.enterInitializationMode()
        # one fmi2Set<Type> call per type for all the values (in the given order), not one per value
        batches: dict[str, tuple[list[int], list]] = {}
        for name, value in params.items():
            for vname, x in self._scalars(name, value):
                refs, values = batches.setdefault(self._var(vname).type, ([], []))
                refs.append(self.vars[vname].valueReference)
                values.append(x)
        for kind, (refs, values) in batches.items():
            self._set(kind, refs, values)
        self.fmu.exitInitializationMode()

    def _var(self, name: str):
        v = self.vars.get(name)
        if v is None:
            raise FmuMissing(f"{self.path.name} has no parameter {name!r}: rebuild the FMUs")
        return v

    @staticmethod
    def _scalars(name: str, value) -> list[tuple[str, Any]]:
        """``[(scalar name, value)]`` of a parameter value: a tuple/list becomes name[1], name[2], ..."""
        if isinstance(value, (tuple, list)):
            return [(f"{name}[{i + 1}]", x) for i, x in enumerate(value)]
        return [(name, value)]

    def _set(self, kind: str, refs: list[int], values: list) -> None:
        if kind == "Real":
            self.fmu.setReal(refs, [float(x) for x in values])
        elif kind == "Integer":
            self.fmu.setInteger(refs, [int(x) for x in values])
        elif kind == "Boolean":
            self.fmu.setBoolean(refs, [bool(x) for x in values])
        elif kind == "String":
            self.fmu.setString(refs, [str(x) for x in values])

    def set_param(self, name: str, value) -> None:
        """One parameter (a tuple/list: its components) with its own fmi2Set<Type> call."""
        for vname, x in self._scalars(name, value):
            self._set(self._var(vname).type, [self.vars[vname].valueReference], [x])

    def close(self) -> None:
        """Terminate and free the instance, then delete the folder the FMU was extracted to (as
        fmpy's simulate_fmu does; the slave's code is imported by then)."""
        import shutil
        if self.closed:
            return
        self.closed = True  # stages and calls on a freed instance would reach freed memory
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()
            shutil.rmtree(self.unzip, ignore_errors=True)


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
    controller interface (a :class:`tedhr_fmu.mavlink_bridge.hil_client.HilController`) in place of the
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


class FmuSystem:
    """The closed loop of FMUs for one controller; ``fly`` may be called many times."""

    def __init__(self, controller: str, fmu_dir: Path | None = None, ssp: Path | None = None,
                 external=None) -> None:
        """``external``: an object with the core controller interface (e.g. a
        :class:`tedhr_fmu.mavlink_bridge.hil_client.HilController` driving a ``tedhr bridge --mode hil``)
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
                       sc.kpi.diverge_distance, record, progress)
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
                                 sc.vehicle.spin_max, sc.kpi.diverge_distance, record)
        if result is None:  # a side's C function failed: which stage, operation and call it says
            for stages in (ps.stages, cs.stages):
                st = stages.c.status
                if st > 1:
                    raise stages.failure(st)
            raise RuntimeError("a compiled FMU flight stopped on a failure no side reports")
        return result


_SYSTEMS: dict[tuple, FmuSystem] = {}


def fly_fmus(controller: str, sc: Scenario, fmu_dir: Path | None = None,
             progress: Callable[[float], None] | None = None, record: bool = True,
             ssp: Path | None = None, hil: str | None = None) -> FlightResult:
    """One flight through the FMUs (wired as the SSP says); the instances are kept and reset for the
    next flight. ``hil``: a pymavlink URL of a ``tedhr bridge --mode hil`` that replaces the controller FMU."""
    key = (controller, str(fmu_dir), str(ssp), hil, sc.reference.attitude if hil else None)
    system = _SYSTEMS.get(key)
    if system is None:
        external = None
        if hil is not None:
            from tedhr_fmu.mavlink_bridge.hil_client import HilController
            external = HilController(hil, controller, sc.reference.attitude, rate=sc.timing.rate,
                                     vehicle=sc.vehicle, timeout=5.0)
        system = _SYSTEMS[key] = FmuSystem(controller, fmu_dir, ssp, external)
    return system.fly(sc, progress, record)


def close_all() -> None:
    """Free every cached FMU system (registered at exit: free the instances before the interpreter
    finalises, which pythonfmu 0.7.0's wrapper does not survive reliably)."""
    while _SYSTEMS:
        _, system = _SYSTEMS.popitem()
        try:
            system.close()
            if system.external is not None and hasattr(system.external, "close"):
                system.external.close()
        except Exception:  # noqa: BLE001 - best effort at exit
            pass


atexit.register(close_all)
# Dask's workers are multiprocessing children, which end with os._exit: atexit never runs there,
# multiprocessing's exit finalizers do (without this each worker left its FMUs' folders behind)
multiprocessing.util.Finalize(None, close_all, exitpriority=0)
