"""Co-simulation stages as lists of FMI operations, each stage run in one call.

A :class:`Link` is one FMU's side of the loop: the value references of the Real inputs the
master sets and of the outputs it reads, each with a buffer (a ctypes array and a numpy view
of it). A :class:`Stage` is a list of operations on links, in order:

- ``exchange(link, slot)``: fmi2SetReal(inputs) (unless there are none), fmi2DoStep(t, h) with
  (t, h) the ``slot``-th pair passed to the stage, fmi2GetReal(outputs);
- ``get(link)``: fmi2GetReal(outputs) only;
- ``copy(src, dst)``: numpy views of buffers, an output wired to an input (an SSP connection).

Stages run in C (``fmi2_program.c``, compiled once per machine and cached next to the FMUs),
which calls the FMUs' exported functions directly: a plant interval or a control instant is one
ctypes call instead of up to nine calls and the copies between them. Where no C compiler is
found (or ``TEDHR_MASTER_KERNEL=python``) the same operations run in Python with the same
results, bit for bit (tests/test_master.py).

:class:`PlantStages` and :class:`ControlStages` are the timeline's two sides as pairs of stages
(the first interval or instant of a flight, and the others) with the rule that gives them their
times: :func:`tedhr_fmu.schedule.plant_exchange` and :func:`tedhr_fmu.schedule.control_exchange`,
the functions the flight's event table is made with (:mod:`tedhr_fmu.schedule`), which the Python
runner calls; in C (``tedhr_plant_advance``, ``tedhr_control_step``, their C form, proven equal to
the table's columns by tests/test_timing_rule.py) they are also the C functions the compiled
timeline calls (:func:`tedhr_fmu.compiled_flight.fly_external`).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tedhr_fmu.schedule import control_exchange, plant_exchange

SOURCE = Path(__file__).resolve().parent / "fmi2_program.c"
ENV = "TEDHR_MASTER_KERNEL"
"""``python`` runs the stages in Python; anything else (or unset) asks for the C kernel."""
EXCHANGE, GET, COPY = 0, 1, 2
CALLS = ("fmi2SetReal", "fmi2DoStep", "fmi2GetReal")


class _Op(ctypes.Structure):
    """``Op`` of fmi2_program.c."""
    _fields_ = [("kind", ctypes.c_int), ("slot", ctypes.c_int), ("comp", ctypes.c_void_p),
                ("set_real", ctypes.c_void_p), ("do_step", ctypes.c_void_p), ("get_real", ctypes.c_void_p),
                ("vin", ctypes.c_void_p), ("nin", ctypes.c_size_t), ("in_", ctypes.c_void_p),
                ("vout", ctypes.c_void_p), ("nout", ctypes.c_size_t), ("out", ctypes.c_void_p)]


class _PlantSideC(ctypes.Structure):
    """``PlantSide`` of fmi2_program.c."""
    _fields_ = [("first", ctypes.c_void_p), ("n_first", ctypes.c_size_t), ("interval", ctypes.c_void_p),
                ("n_interval", ctypes.c_size_t), ("t_wind", ctypes.c_double), ("status", ctypes.c_int),
                ("where", ctypes.c_int * 3)]


class _ControlSideC(ctypes.Structure):
    """``ControlSide`` of fmi2_program.c."""
    _fields_ = [("first", ctypes.c_void_p), ("n_first", ctypes.c_size_t), ("control", ctypes.c_void_p),
                ("n_control", ctypes.c_size_t), ("dt", ctypes.c_double), ("t_prev", ctypes.c_double),
                ("started", ctypes.c_int), ("status", ctypes.c_int), ("where", ctypes.c_int * 3)]


class Link:
    """One FMU instance's Real inputs and outputs with their buffers; ``ain``/``aout`` are numpy
    views of the buffers (written and read in place: copy what must outlive the next stage)."""

    def __init__(self, fmu, inputs: list[str], outputs: list[str]) -> None:
        from fmpy.fmi2 import fmi2Real
        self.fmu = fmu
        self.vin, self.vout = fmu.vr(inputs), fmu.vr(outputs)
        self.bin, self.bout = (fmi2Real * len(inputs))(), (fmi2Real * len(outputs))()
        self.ain = np.ctypeslib.as_array(self.bin) if inputs else np.zeros(0)
        self.aout = np.ctypeslib.as_array(self.bout) if outputs else np.zeros(0)
        self.nin, self.nout = ctypes.c_size_t(len(inputs)), ctypes.c_size_t(len(outputs))
        self.comp = ctypes.c_void_p(fmu.fmu.component)
        self.functions = {name: fmu.function(name) for name in CALLS}


@dataclass(frozen=True)
class Operation:
    kind: int
    link: Link | None = None
    slot: int = 0
    src: np.ndarray | None = None
    dst: np.ndarray | None = None


def exchange(link: Link, slot: int) -> Operation:
    return Operation(EXCHANGE, link, slot)


def get(link: Link) -> Operation:
    return Operation(GET, link)


def copy(src: np.ndarray, dst: np.ndarray) -> Operation:
    """The C kernel copies by address: both must be contiguous float64 vectors of one length."""
    if src.shape != dst.shape:
        raise ValueError(f"a connection of {src.shape[0]} values into {dst.shape[0]} inputs")
    for a in (src, dst):
        if a.dtype != np.float64 or a.ndim != 1 or not a.flags.c_contiguous:
            raise ValueError("a connection needs contiguous float64 vectors (a slice with step 1 of a buffer)")
    return Operation(COPY, src=src, dst=dst)


class StageFailed(Exception):
    """An FMI call of a stage returned a status above fmi2Warning."""

    def __init__(self, link: Link, function: str, status: int) -> None:
        super().__init__(f"{link.fmu.path.name}: {function} returned status {status}")
        self.link, self.function, self.status = link, function, status


class Stage:
    """``stage(t0, h0, t1, h1, ...)`` runs the operations; raises :class:`StageFailed`.
    ``slots``: the number of (t, h) pairs a call passes (default: those the exchanges use)."""

    def __init__(self, ops: list[Operation], kernel: ctypes.CDLL | None, slots: int | None = None) -> None:
        self.ops = ops
        used = 1 + max((op.slot for op in ops if op.kind == EXCHANGE), default=-1)
        if slots is not None and slots < used:
            raise ValueError(f"an exchange uses (t, h) slot {used - 1} of a stage given {slots} slots")
        self.slots = used if slots is None else slots
        self._th = (ctypes.c_double * max(2 * self.slots, 1))()
        self._where = (ctypes.c_int * 2)()
        self._run = self._run_c if kernel is not None else self._run_py
        self.table = None
        if kernel is not None:
            self.table = self._table = (_Op * len(ops))(*map(self._c_op, ops))
            self._n = ctypes.c_size_t(len(ops))
            self._kernel = kernel.tedhr_run
            self._kernel.restype = ctypes.c_int
            self._kernel.argtypes = None

    @staticmethod
    def _c_op(op: Operation) -> _Op:
        addr = ctypes.addressof
        if op.kind == COPY:
            return _Op(kind=COPY, nin=op.src.shape[0], in_=op.src.ctypes.data, out=op.dst.ctypes.data)
        ln = op.link
        fn = {k: ctypes.cast(f, ctypes.c_void_p).value for k, f in ln.functions.items()}
        nin = len(ln.bin) if op.kind == EXCHANGE else 0
        return _Op(kind=op.kind, slot=op.slot, comp=ln.comp.value, set_real=fn["fmi2SetReal"],
                   do_step=fn["fmi2DoStep"], get_real=fn["fmi2GetReal"], vin=addr(ln.vin), nin=nin,
                   in_=addr(ln.bin), vout=addr(ln.vout), nout=len(ln.bout), out=addr(ln.bout))

    def __call__(self, *th: float) -> None:
        if len(th) != 2 * self.slots:
            raise TypeError(f"a stage of {self.slots} (t, h) slots called with {len(th)} times")
        self._run(th)

    def _run_c(self, th) -> None:
        buf = self._th
        for i, x in enumerate(th):
            buf[i] = x
        st = self._kernel(self._table, self._n, buf, self._where)
        if st > 1:
            raise self.failure(self._where[0], self._where[1], st)

    def failure(self, op: int, call: int, status: int) -> StageFailed:
        """The error of the ``op``-th operation's ``call`` (0 set, 1 doStep, 2 get) returning ``status``."""
        return StageFailed(self.ops[op].link, CALLS[call], status)

    def _run_py(self, th) -> None:
        c_double = ctypes.c_double
        for op in self.ops:
            if op.kind == COPY:
                op.dst[:] = op.src
                continue
            ln, f = op.link, op.link.functions
            if op.kind == EXCHANGE:
                if ln.nin.value:
                    self._check(ln, "fmi2SetReal", f["fmi2SetReal"](ln.comp, ln.vin, ln.nin, ln.bin))
                self._check(ln, "fmi2DoStep", f["fmi2DoStep"](ln.comp, c_double(th[2 * op.slot]),
                                                             c_double(th[2 * op.slot + 1]), 1))
            if ln.nout.value:
                self._check(ln, "fmi2GetReal", f["fmi2GetReal"](ln.comp, ln.vout, ln.nout, ln.bout))

    @staticmethod
    def _check(link: Link, function: str, status: int) -> None:
        if status > 1:
            raise StageFailed(link, function, status)


def _c_side(kernel: ctypes.CDLL, name: str, argtypes: list) -> ctypes._CFuncPtr:
    f = getattr(kernel, name)
    f.restype = ctypes.c_int
    f.argtypes = argtypes
    return f


class _Side:
    """Two stages (the first of a flight, the others) run by a C side function or, without the
    kernel, by the same rule in Python. ``function``, ``context``: the C function's address and
    its argument's (None without the kernel), for a compiled driver."""

    def __init__(self, first: Stage, other: Stage, kernel: ctypes.CDLL | None, struct, name: str,
                 argtypes: list) -> None:
        self.stages = first, other
        self.c = None
        self.function = self.context = None
        if kernel is not None:
            self.c = struct(ctypes.cast(first.table, ctypes.c_void_p), len(first.ops),
                            ctypes.cast(other.table, ctypes.c_void_p), len(other.ops))
            self._fn = _c_side(kernel, name, [ctypes.c_void_p] + argtypes)
            self._ref = ctypes.byref(self.c)
            self.function = ctypes.cast(self._fn, ctypes.c_void_p).value
            self.context = ctypes.addressof(self.c)

    def failure(self, status: int) -> StageFailed:
        """The error of the C side's last call that returned ``status`` (> fmi2Warning)."""
        stage, op, call = self.c.where
        return self.stages[stage].failure(op, call, status)


class PlantStages(_Side):
    """The plant side's stages: ``first(0, 0, t0, t1 - t0)`` (the plant with the wind's start outputs
    held) and ``interval(t_w, t0 - t_w, t0, t1 - t0)`` (the wind from its time t_w to t0, then the
    plant): the wind is sampled at the start of each interval and held over it
    (:func:`tedhr_fmu.schedule.plant_exchange`)."""

    def __init__(self, first: Stage, interval: Stage, kernel: ctypes.CDLL | None) -> None:
        super().__init__(first, interval, kernel, _PlantSideC, "tedhr_plant_advance",
                         [ctypes.c_double, ctypes.c_double])
        self.restart()

    def restart(self) -> None:
        """A new flight: the wind FMU at t = 0."""
        self._t_wind = 0.0
        if self.c is not None:
            self.c.t_wind, self.c.status = 0.0, 0

    @property
    def t_wind(self) -> float:
        """The wind FMU's time."""
        return self.c.t_wind if self.c is not None else self._t_wind

    def advance(self, t0: float, t1: float) -> None:
        if self.c is not None:
            st = self._fn(self._ref, t0, t1)
            if st > 1:
                raise self.failure(st)
            return
        stage, t_w, h_w, t_p, h_p, t_wind = plant_exchange(self._t_wind, t0, t1)  # tedhr_plant_advance
        self.stages[stage](t_w, h_w, t_p, h_p)
        self._t_wind = t_wind


class ControlStages(_Side):
    """The control side's stages: ``first(0, t, 0, 0, t, dt)`` and ``control(t_prev, t - t_prev,
    t_prev, t - t_prev, t, dt)``, slots sensors and reference (from the previous instant; the first
    instant keeps the reference's start outputs), controller (:func:`tedhr_fmu.schedule.control_exchange`)."""

    def __init__(self, first: Stage, control: Stage, kernel: ctypes.CDLL | None) -> None:
        super().__init__(first, control, kernel, _ControlSideC, "tedhr_control_step", [ctypes.c_double])
        self.restart(0.01)

    def restart(self, dt: float) -> None:
        """A new flight with control period ``dt``: the next instant is its first."""
        self.dt = float(dt)
        self._t_prev: float | None = None
        if self.c is not None:
            self.c.dt, self.c.started, self.c.t_prev, self.c.status = self.dt, 0, 0.0, 0

    def step(self, t: float) -> None:
        if self.c is not None:
            st = self._fn(self._ref, t)
            if st > 1:
                raise self.failure(st)
            return
        started = self._t_prev is not None  # tedhr_control_step, in Python
        stage, *th = control_exchange(started, self._t_prev if started else 0.0, t, self.dt)
        self.stages[stage](*th)
        self._t_prev = t


_KERNELS: dict[tuple[str, str], tuple[ctypes.CDLL | None, str]] = {}


def kernel(cache_dir: Path) -> tuple[ctypes.CDLL | None, str]:
    """:func:`load_kernel`, once per process and folder."""
    key = (str(Path(cache_dir).resolve()), os.environ.get(ENV, ""))
    if key not in _KERNELS:
        _KERNELS[key] = load_kernel(Path(key[0]))
    return _KERNELS[key]


def user_cache() -> Path:
    """Where the kernel goes when the FMUs' folder is not writable: $XDG_CACHE_HOME/tedhr-fmu."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "tedhr-fmu"


def load_kernel(cache_dir: Path) -> tuple[ctypes.CDLL | None, str]:
    """(the C kernel, "") or (None, why the stages run in Python). The library is compiled once
    into ``cache_dir`` (else, if that is not writable, :func:`user_cache`) under a name holding its
    source hash, through a temporary file and an atomic rename (concurrent workers compile it side
    by side; one file wins, both are good)."""
    if os.environ.get(ENV, "").strip().lower() == "python":
        return None, f"{ENV}=python"
    try:
        digest = hashlib.sha256(SOURCE.read_bytes()).hexdigest()[:16]
    except OSError as e:
        return None, f"the kernel's source is not installed ({e}); reinstall tedhr-fmu"
    name = f"fmi2_program-{digest}.so"
    folders = [Path(cache_dir), user_cache()]
    lib = next((d / name for d in folders if (d / name).is_file()), None)
    why = ""
    for d in folders if lib is None else ():
        lib, why = _compile_into(d / name)
        if lib is not None or not why.startswith("cannot write"):
            break
    if lib is None:
        return None, why
    try:
        return ctypes.CDLL(str(lib)), ""
    except OSError as e:
        return None, f"cannot load {lib}: {e}"


def _compile_into(lib: Path) -> tuple[Path | None, str]:
    from tedhr_fmu.fmus.native import compile_library
    try:
        lib.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix=".kernel-", dir=lib.parent) as tmp:
            out, why = compile_library(SOURCE, Path(tmp) / lib.name, python=False)
            if out is None:
                return None, why
            os.replace(out, lib)
        for old in lib.parent.glob("fmi2_program-*.so"):  # builds of earlier sources
            if old != lib:
                old.unlink(missing_ok=True)
    except OSError as e:
        return None, f"cannot write the C kernel to {lib.parent}: {e}"
    return lib, ""
