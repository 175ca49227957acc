"""The timing rule is defined once (tedhr_fmu.schedule): the table is the rule of docs/design.md §5.1,
and every driver does what the table says, event kind by event kind, for delays 0, 7 ms (< the step),
12 ms (not a multiple of it) and 25 ms (> 2 steps), for a flight that runs to its end, one that stops
between a sample and its step, and the bridge's endless timeline cut there:

- the timeline's Python driver (tedhr_fmu.timeline) on recording sides and on the core's sides;
- the whole flight in one compiled call (tedhr_fmu.sides.fly_into) on recording C functions and, in
  plain Python (TEDHR_JIT=0, a subprocess), on the core's sides;
- the FMU master's stages, by the C kernel and by its Python runner, on recording stand-ins for the
  FMUs (their fmi2SetReal/fmi2DoStep/fmi2GetReal are C callbacks), under both drivers;
- the bridge's FMU world and controller (their sensors' and controller's communication points).

Each driver's record is compared with what the table's columns say, float bits included."""

from __future__ import annotations

import ctypes
import heapq
import itertools
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from tedhr_fmu import schedule as S
from tedhr_fmu.schedule import CONTROL, END, FIRST, NEXT, NONE, SAMPLE, endless, flight_steps
from tedhr_fmu.signals import MEASUREMENT, PLANT_SIDE, REFERENCE, STATE
from tedhr_fmu.timeline import Timeline, fly

RATE = 100.0
DELAYS = [0.0, 0.007, 0.012, 0.025]
N = 23  # control steps of the flights below (0.23 s)
ROOT = Path(__file__).resolve().parents[1]


def _h(x: float) -> str:
    return float(x).hex()  # exact, and -0.0 is not 0.0


def _bits(seq) -> list:
    return [tuple(_h(v) if isinstance(v, float) else v for v in item) for item in seq]


# ------------------------------------------------------------------ the table is the rule

def _stream(rate, delay, steps=None):
    """The rule's events as first stated: SAMPLE k at k / rate - delay (kept when >= -1e-12, times
    below 0 made 0), CONTROL k at k / rate, merged in time order to 12 decimals, samples first."""
    ks = range(steps) if steps is not None else itertools.count()
    controls = ((k / rate, CONTROL, k) for k in ks)
    ks = range(steps) if steps is not None else itertools.count()
    samples = ((k / rate - delay, SAMPLE, k) for k in ks)
    samples = ((t, kind, k) for t, kind, k in samples if t >= -1e-12)
    for t, kind, k in heapq.merge(controls, samples, key=lambda e: (round(e[0], 12), e[1])):
        yield max(t, 0.0), kind, k


def _fold(events, rate):
    """The rule's intervals and holds as stated, row by row (the table's other columns)."""
    rows, t_cur, u_k, t_wind, t_prev = [], 0.0, -1, 0.0, None
    dt = 1.0 / rate
    for t, kind, k in events:
        row = {"t0": t_cur, "u_k": u_k, "advance": t > t_cur + 1e-12, "plant": None, "control": None}
        if row["advance"]:  # the wind from its time to t0 and held, except over the first interval
            row["plant"] = ((NEXT, t_wind, t_cur - t_wind) if t_cur > t_wind + 1e-12 else (FIRST, 0.0, 0.0)) \
                + (t_cur, t - t_cur)
            t_wind = t_cur if row["plant"][0] == NEXT else t_wind
            t_cur = t
        row["t1"] = t_cur
        if kind == CONTROL:  # sensors and reference from the previous instant; the controller (t, dt)
            t_s = 0.0 if t_prev is None else t_prev
            row["control"] = (FIRST, t_s, t - t_s, 0.0, 0.0, t, dt) if t_prev is None else \
                (NEXT, t_s, t - t_s, t_prev, t - t_prev, t, dt)
            t_prev, u_k = t, k
        rows.append(row)
    return rows


def _columns_follow_the_rule(table, rows, rate, delay):
    assert len(rows) == len(table)
    for e, r in enumerate(rows):
        assert _h(table.t0[e]) == _h(r["t0"]) and _h(table.t1[e]) == _h(r["t1"]), e
        assert bool(table.advance[e]) == r["advance"] and table.u_k[e] == r["u_k"], e
        if r["plant"] is None:
            assert table.plant_stage[e] == NONE and np.isnan(table.plant_th[e]).all()
        else:
            assert (table.plant_stage[e], *map(_h, table.plant_th[e])) == (r["plant"][0], *map(_h, r["plant"][1:]))
        if r["control"] is None:
            assert table.control_stage[e] == NONE and np.isnan(table.control_th[e]).all()
        else:
            assert (table.control_stage[e], *map(_h, table.control_th[e])) == \
                (r["control"][0], *map(_h, r["control"][1:]))
            k = int(table.k[e])
            assert bool(table.sampled[e]) == (k / rate - delay >= -1e-12)


@pytest.mark.parametrize("rate", [RATE, 3.0, 250.0, 7.0])
@pytest.mark.parametrize("delay", DELAYS + [0.01, 0.02, 0.03, 1 / 3, 0.5e-12, 1.5e-12, 0.0123456789])
def test_the_table_is_the_rule(rate, delay):
    """The flight's table: its SAMPLE and CONTROL rows are the rule's events (bits), then one END
    row at N / rate; the intervals, holds and communication points follow the rule row by row."""
    for n in (0, 1, 2, 5, N, 301):
        table = flight_steps(rate, delay, n)
        assert _bits(table.events) == _bits(_stream(rate, delay, n))
        assert table.kind[-1] == END and table.k[-1] == n and _h(table.t[-1]) == _h(n / rate)
        assert (table.kind == END).sum() == 1 and (table.kind == CONTROL).sum() == n
        _columns_follow_the_rule(table, _fold(list(_stream(rate, delay, n)) + [(n / rate, END, n)], rate),
                                 rate, delay)
        # the intervals tile [0, N / rate]
        adv = table.advance
        assert np.array_equal(table.t0[adv][1:], table.t1[adv][:-1]) and (not adv.any() or table.t0[adv][0] == 0.0)
        assert (table.t1 > table.t0).sum() == adv.sum() and (adv.sum() == 0 or table.t1[adv][-1] == n / rate)
        assert (table.u_k[adv] >= 0).all()  # u is held only once the first control has run


@pytest.mark.parametrize("block", [7, 13, 1000])
@pytest.mark.parametrize("delay", DELAYS + [0.01, 0.3])
def test_the_endless_table_is_the_rule_across_its_blocks(delay, block):
    events = list(itertools.islice(_stream(RATE, delay), 700))
    blocks = endless(RATE, delay, block)
    rows = []
    while len(rows) < 700:
        b = next(blocks)
        assert b.steps is None and END not in b.kind
        rows += [(b, e) for e in range(len(b))]
    rows = rows[:700]
    assert _bits(((float(b.t[e]), int(b.kind[e]), int(b.k[e])) for b, e in rows)) == _bits(events)
    fold = _fold(events, RATE)
    for (b, e), r in zip(rows, fold):  # the columns continue from block to block
        assert _h(b.t0[e]) == _h(r["t0"]) and _h(b.t1[e]) == _h(r["t1"]) and b.u_k[e] == r["u_k"]
        if r["plant"] is not None:
            assert (b.plant_stage[e], *map(_h, b.plant_th[e])) == (r["plant"][0], *map(_h, r["plant"][1:]))
        if r["control"] is not None:
            assert (b.control_stage[e], *map(_h, b.control_th[e])) == (r["control"][0], *map(_h, r["control"][1:]))


def test_a_flight_table_is_cached_and_read_only():
    a = S.flight_schedule(RATE, 0.012, 60.0)
    assert S.flight_schedule(RATE, 0.012, 60.0) is a and a.steps == 6000
    with pytest.raises(ValueError):
        a.t[0] = 1.0
    with pytest.raises(ValueError, match="delay >= 0"):
        S.flight_schedule(RATE, -0.001, 1.0)


# ------------------------------------------------------------------ what each driver must do

def expected_sides(table, stop=None):
    """What the sides of a timeline are asked, from the table: ``("advance", t0, t1, u_k)`` for an
    interval (u of step u_k held), ``("control", t_k, t_sample)`` at CONTROL k, the sample the state
    at SAMPLE k's time (the plant's clock there) or the initial state (t = 0). ``stop``: the rows up
    to CONTROL ``stop`` (its control done, nothing after: a flight that stops at that step)."""
    out, kept = [], {}
    for e in range(len(table)):
        if table.advance[e]:
            out.append(("advance", float(table.t0[e]), float(table.t1[e]), float(table.u_k[e])))
        kind, k = int(table.kind[e]), int(table.k[e])
        if kind == SAMPLE:
            kept[k] = float(table.t1[e])
        elif kind == CONTROL:
            out.append(("control", float(table.t[e]), kept[k] if table.sampled[e] else 0.0))
            if k == stop:
                break
    return out


def expected_fmus(table, upto=None):
    """The doSteps of the master's FMUs, from the table's communication points: per interval the wind
    (NEXT; with the plant's p[1], its clock, at t0) and the plant (with the u held); per control
    instant the sensors (with the sample's clock), the reference (NEXT) and the controller."""
    out, kept, clock = [], {}, 0.0
    for e in range(len(table) if upto is None else upto):
        if table.advance[e]:
            tw, hw, tp, hp = (float(x) for x in table.plant_th[e])
            if table.plant_stage[e] == NEXT:
                out.append(("wind", tw, hw, clock))
            out.append(("plant", tp, hp, float(table.u_k[e])))
            clock = tp + hp
        kind, k = int(table.kind[e]), int(table.k[e])
        if kind == SAMPLE:
            kept[k] = clock
        elif kind == CONTROL:
            ts, hs, tr, hr, tc, hc = (float(x) for x in table.control_th[e])
            out.append(("sensors", ts, hs, kept[k] if table.sampled[e] else 0.0))
            if table.control_stage[e] == NEXT:
                out.append(("reference", tr, hr))
            out.append(("controller", tc, hc))
    return out


def _row_of_control(table, k):
    return int(np.flatnonzero((table.kind == CONTROL) & (table.k == k))[0])


class ClockPlant:
    """A plant side whose position is the time it has reached; it records what it is asked."""

    def __init__(self, log):
        self.log, self.y = log, np.zeros(PLANT_SIDE.size)

    def start(self):
        self.y[:] = 0.0
        self.y[PLANT_SIDE["q"]] = (1.0, 0.0, 0.0, 0.0)
        return self.y

    def advance(self, t0, t1, u):
        self.log.append(("advance", t0, t1, float(u[0])))
        self.y[0] = t1
        self.y[PLANT_SIDE["u_applied"]] = u
        return self.y


class StepControl:
    """A control side commanding u = k at step k (NaN at ``bad_at``); it records the sample's clock."""

    def __init__(self, log, bad_at=None):
        self.log, self.bad_at = log, bad_at
        self.m, self.r = np.zeros(MEASUREMENT.size), np.zeros(REFERENCE.size)
        self.r[REFERENCE["q_r"]] = (1.0, 0.0, 0.0, 0.0)

    def start(self):
        self.k = 0

    def step(self, t, sample):
        self.log.append(("control", t, float(sample[0])))
        u = np.full(6, float(self.k))
        if self.k == self.bad_at:
            u[:] = np.nan
        self.k += 1
        return u, self.m, self.r


@pytest.mark.parametrize("delay", DELAYS)
def test_the_python_driver_runs_the_table(delay):
    table = flight_steps(RATE, delay, N)
    log = []
    fly(ClockPlant(log), StepControl(log), RATE, delay, N / RATE, 1e9, 1e9, record=False)
    assert _bits(log) == _bits(expected_sides(table))
    # a flight that stops at step 9 (u not finite): with 25 ms, after the samples of steps 10 and 11
    log = []
    fly(ClockPlant(log), StepControl(log, bad_at=9), RATE, delay, N / RATE, 1e9, 1e9, record=False)
    assert _bits(log) == _bits(expected_sides(table, stop=9))


_COLUMNS = ("kind", "k", "t", "advance", "t0", "t1", "u_k", "sampled", "plant_stage", "plant_th", "control_stage",
            "control_th")


class _Rows(SimpleNamespace):
    def __len__(self):
        return len(self.kind)


def _endless_rows(delay: float, block: int, upto: int) -> _Rows:
    """The endless table's first rows, up to the row of CONTROL ``upto`` (included), blocks joined."""
    blocks = endless(RATE, delay, block)
    parts = [next(blocks)]
    while not ((parts[-1].kind == CONTROL) & (parts[-1].k == upto)).any():
        parts.append(next(blocks))
    rows = _Rows(**{c: np.concatenate([getattr(b, c) for b in parts]) for c in _COLUMNS})
    last = _row_of_control(rows, upto)
    return _Rows(**{c: getattr(rows, c)[: last + 1] for c in _COLUMNS})


@pytest.mark.parametrize("delay", DELAYS)
def test_the_endless_timeline_runs_the_endless_table(delay, monkeypatch):
    """The bridge's timeline, across blocks of 7 steps, cut after step 17 with the samples of the next
    steps already kept (25 ms: those of steps 18 to 20): the endless table's rows up to CONTROL 18,
    whose control is not run yet."""
    monkeypatch.setattr(S, "BLOCK", 7)
    log = []
    tl = Timeline(ClockPlant(log), StepControl(log), RATE, delay)
    tl.start()
    for _ in range(18):
        tl.control()
        tl.advance()
    rows = _endless_rows(delay, 7, 18)
    assert _bits(log) == _bits(expected_sides(rows)[:-1])
    assert tl.t == float(rows.t[-1]) and not tl.done
    waiting = sorted(int(k) for kind, k in zip(rows.kind, rows.k) if kind == SAMPLE and k >= 18)
    assert sorted(tl._buffer) == waiting and waiting[-1] == {0.0: 18, 0.007: 18, 0.012: 19, 0.025: 20}[delay]


# --- the core's sides: the Python driver in process, the compiled flight in plain Python

_CORE_RECORDER = textwrap.dedent("""
    import json, sys
    import numpy as np
    import tedhr_fmu.{module} as m
    from tedhr_fmu.controllers import make_controller
    from tedhr_fmu.loop import simulate
    from tedhr_fmu.params import SensorParams, TimingParams, VehicleParams, WindParams
    from tedhr_fmu.references import make_reference

    log = []
    advance, control = m.plant_side_into, m.control_side_hc_into

    def plant_side_into(t0, t1, u, x, *rest):
        code = advance(t0, t1, u, x, *rest)
        log.append(("advance", t0, t1, u.tolist(), x.tolist()))
        return code

    def control_side_hc_into(t, xs, *rest):
        code = control(t, xs, *rest)
        log.append(("control", t, xs.tolist(), rest[-3].tolist()))  # rest[-3]: u
        return code

    m.plant_side_into, m.control_side_hc_into = plant_side_into, control_side_hc_into
    delay, n, compiled = float(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "1"
    v = VehicleParams()
    r = simulate(make_controller("hc", v, rate=100.0), make_reference("steps"), vehicle=v,
                 wind=WindParams(), sensors=SensorParams(enabled=False),
                 timing=TimingParams(rate=100.0, delay=delay, duration=n / 100.0), x0=np.array({x0}),
                 compiled=compiled)
    print(json.dumps({{"log": [[x.hex() if isinstance(x, float) else x for x in e] for e in log],
                      "x0": r.series["p"][0].tolist()}}))
""")


def _core_flight(delay: float, compiled: bool, n: int = N) -> list:
    """The core's sides' calls in one flight (HC, steps, wind, no noise) in plain Python (TEDHR_JIT=0),
    where the compiled flight's calls of the sides can be recorded: by fly_into, or by the driver."""
    module = "sides" if compiled else "loop"
    env = dict(os.environ, TEDHR_JIT="0")
    p = subprocess.run([sys.executable, "-c", _CORE_RECORDER.format(module=module, x0=X0), str(delay), str(n),
                        "1" if compiled else "0"], capture_output=True, text=True, env=env, cwd=str(ROOT),
                       timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])["log"]


X0 = [0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # the core flights' start state


def _check_core_log(log: list, table) -> None:
    """The core sides' calls against the table: the intervals (t0, t1) with u of step u_k held, the
    control steps at t_k on the state kept at SAMPLE k (after the intervals up to it) or the initial
    state."""
    state = x_init = X0
    kept, u_of = {}, {}
    calls = iter(log)
    for e in range(len(table)):
        if table.advance[e]:
            name, t0, t1, u, x = next(calls)
            assert (name, t0, t1) == ("advance", _h(table.t0[e]), _h(table.t1[e])), e
            assert u == u_of[int(table.u_k[e])], e
            state = x
        kind, k = int(table.kind[e]), int(table.k[e])
        if kind == SAMPLE:
            kept[k] = state
        elif kind == CONTROL:
            name, t, xs, u = next(calls)
            assert (name, t) == ("control", _h(table.t[e])), e
            assert xs == (kept[k] if table.sampled[e] else x_init), e
            u_of[k] = u
    assert next(calls, None) is None


@pytest.mark.parametrize("delay", DELAYS)
def test_the_core_sides_on_the_python_driver_run_the_table(delay, monkeypatch):
    import tedhr_fmu.loop as loop
    from tedhr_fmu.controllers import make_controller
    from tedhr_fmu.params import SensorParams, TimingParams, VehicleParams, WindParams
    from tedhr_fmu.references import make_reference
    log = []
    advance, control = loop.plant_side_into, loop.control_side_hc_into

    def plant_side_into(t0, t1, u, x, *rest):
        code = advance(t0, t1, u, x, *rest)
        log.append(("advance", _h(t0), _h(t1), u.tolist(), x.tolist()))
        return code

    def control_side_hc_into(t, xs, *rest):
        code = control(t, xs, *rest)
        log.append(("control", _h(t), xs.tolist(), rest[-3].tolist()))
        return code

    monkeypatch.setattr(loop, "plant_side_into", plant_side_into)
    monkeypatch.setattr(loop, "control_side_hc_into", control_side_hc_into)
    v = VehicleParams()
    loop.simulate(make_controller("hc", v, rate=RATE), make_reference("steps"), vehicle=v, wind=WindParams(),
                  sensors=SensorParams(enabled=False), timing=TimingParams(rate=RATE, delay=delay, duration=N / RATE),
                  x0=np.array(X0), compiled=False)
    _check_core_log(log, flight_steps(RATE, delay, N))


@pytest.mark.parametrize("delay", DELAYS)
def test_the_compiled_flight_on_the_core_sides_runs_the_table(delay):
    """fly_into (the same source numba compiles), run in plain Python so its calls of the core's
    sides can be recorded; and its calls are those of the Python driver on the same plain-Python
    kernels, bit for bit."""
    log = _core_flight(delay, compiled=True)
    _check_core_log(log, flight_steps(RATE, delay, N))
    assert log == _core_flight(delay, compiled=False)


# --- the compiled flight on C functions (the master's path), recorded

_ADVANCE = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double)
_STEP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double)


@pytest.mark.parametrize("delay", DELAYS)
def test_the_compiled_flight_on_c_sides_runs_the_table(delay):
    from tedhr_fmu._jit import ENABLED
    from tedhr_fmu.compiled_flight import fly_external
    if not ENABLED:
        pytest.skip("the compiled flight calls C functions only under numba")
    y, sample, meas, ref, u = (np.zeros(PLANT_SIDE.size), np.zeros(STATE.size), np.zeros(MEASUREMENT.size),
                               np.zeros(REFERENCE.size), np.zeros(6))
    y[PLANT_SIDE["q"]] = ref[REFERENCE["q_r"]] = (1.0, 0.0, 0.0, 0.0)
    for bad_at in (None, 9):
        log, k = [], [0]

        def advance(_, t0, t1):
            log.append(("advance", t0, t1, float(u[0])))
            y[0] = t1
            y[PLANT_SIDE["u_applied"]] = u
            return 0

        def step(_, t):
            log.append(("control", t, float(sample[0])))
            u[:] = np.nan if k[0] == bad_at else float(k[0])
            k[0] += 1
            return 0

        fa, fs = _ADVANCE(advance), _STEP(step)
        y[0], u[:] = 0.0, 0.0
        r = fly_external((ctypes.cast(fa, ctypes.c_void_p).value, 0), (ctypes.cast(fs, ctypes.c_void_p).value, 0),
                         y, sample, meas, ref, u, RATE, delay, N / RATE, 1e9, 1e9, record=False)
        assert r is not None and (r.kpis.samples == N if bad_at is None else r.kpis.diverged)
        assert _bits(log) == _bits(expected_sides(flight_steps(RATE, delay, N), stop=bad_at))


# --- the master's stages: C kernel and Python runner, on recording stand-ins for the FMUs

_SET = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t,
                        ctypes.POINTER(ctypes.c_double))
_DO = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)


class FakeFmu:
    """A stand-in for one FMI 2.0 co-simulation FMU: fmi2SetReal, fmi2DoStep and fmi2GetReal are C
    callbacks, called by the master's C kernel and by its Python runner as an FMU's own functions.
    Each doStep is logged as (name, t, h, what it was given: the plant's u[1], the wind's p[1], the
    sensors' sample p[1]); the plant's p[1] output is its time."""

    TRACE = {"plant": "u[1]", "wind": "p[1]", "sensors": "p[1]"}

    def __init__(self, name: str, folder: Path, log: list) -> None:
        self.name, self.path, self.log = name, folder / f"{name}.fmu", log
        self.fmu = SimpleNamespace(component=None)
        self.refs: dict[str, int] = {}
        self.values: dict[int, float] = {}
        self.time, self.steps = 0.0, 0
        self._functions = {"fmi2SetReal": _SET(self._set), "fmi2DoStep": _DO(self._do),
                           "fmi2GetReal": _SET(self._get)}

    # what the master's Fmu offers its sides
    def vr(self, names):
        refs = [self.refs.setdefault(n, len(self.refs)) for n in names]
        return (ctypes.c_uint * len(refs))(*refs)

    def function(self, name):
        return self._functions[name]

    def link(self, inputs, outputs):
        from tedhr_fmu.orchestrator.host.program import Link
        return Link(self, inputs, outputs)

    def stage(self, ops, slots=None):
        from tedhr_fmu.orchestrator.host.program import Stage, kernel
        return Stage(ops, kernel(self.path.parent)[0], slots)

    def value(self, name: str) -> float:
        return self.values.get(self.refs.get(name, -1), 0.0)

    def output(self, name: str) -> float:
        if self.name == "plant":
            return {"p[1]": self.time, "q[1]": 1.0}.get(name, self.value("u[1]") if name.startswith("u_applied")
                                                          else 0.0)
        if self.name == "controller":
            return float(self.steps - 1) if name.startswith("u[") else 0.0
        return 1.0 if name in ("q_m[1]", "q_r[1]", "rho") else 0.0

    def _set(self, _, vr, n, value):
        for i in range(n):
            self.values[vr[i]] = value[i]
        return 0

    def _do(self, _, t, h, __):
        trace = self.TRACE.get(self.name)
        self.log.append((self.name, t, h) + ((self.value(trace),) if trace else ()))
        self.time, self.steps = t + h, self.steps + 1
        return 0

    def _get(self, _, vr, n, value):
        names = {r: nm for nm, r in self.refs.items()}
        for i in range(n):
            value[i] = self.output(names[vr[i]])
        return 0


class _Wiring:
    def inputs(self, start, outputs, end):
        return list(outputs)


def _master_sides(folder: Path, log: list):
    """The master's own sides (orchestrator/host/sides.py), wired as FmuSystem wires them, over stand-ins."""
    from tedhr_fmu.orchestrator.host.sides import FmuControlSide, FmuPlantSide
    plant, wind, sens, ref, ctrl = (FakeFmu(n, folder, log) for n in
                                    ("plant", "wind", "sensors", "reference", "controller"))
    ps = FmuPlantSide(plant, wind, _Wiring(), None)
    cs = FmuControlSide(sens, ref, ctrl, _Wiring(), ps.u_in)
    ps.fused_u = cs.u
    cs.rate = RATE
    return ps, cs


def _runner(which: str, folder: Path, monkeypatch) -> None:
    from tedhr_fmu.orchestrator.host import program
    if which == "python":
        monkeypatch.setenv(program.ENV, "python")
    lib, why = program.kernel(folder)
    if which == "C" and lib is None:
        pytest.skip(f"no C kernel here: {why}")


@pytest.fixture(params=["C", "python"])
def stage_runner(request, tmp_path, monkeypatch):
    """The stages run by the C kernel (compiled into tmp_path), or by the Python runner."""
    _runner(request.param, tmp_path, monkeypatch)
    return request.param, tmp_path


@pytest.mark.parametrize("delay", DELAYS)
def test_the_master_stages_on_the_python_driver_pass_the_tables_points(delay, stage_runner):
    runner, folder = stage_runner
    table = flight_steps(RATE, delay, N)
    for bad_at in (None, 9):
        log = []
        ps, cs = _master_sides(folder, log)
        if bad_at is not None:  # the controller stand-in's u at step 9: not finite
            ctrl = cs.links[2].fmu
            ctrl.output = (lambda f: lambda name: np.nan if f.steps - 1 == bad_at and name.startswith("u[")
                           else FakeFmu.output(f, name))(ctrl)
        assert (ps.stages.c is not None) == (runner == "C")
        fly(ps, cs, RATE, delay, N / RATE, 1e9, 1e9, record=False)
        upto = None if bad_at is None else _row_of_control(table, bad_at) + 1
        assert _bits(log) == _bits(expected_fmus(table, upto)), runner


@pytest.mark.parametrize("delay", DELAYS)
def test_the_master_stages_on_the_compiled_flight_pass_the_tables_points(delay, tmp_path, monkeypatch):
    """The compiled FMU flight: fly_into calling the C kernel's side functions (no Python runner here)."""
    from tedhr_fmu._jit import ENABLED
    from tedhr_fmu.compiled_flight import fly_external
    if not ENABLED:
        pytest.skip("the compiled flight calls the C kernel's side functions under numba")
    _runner("C", tmp_path, monkeypatch)
    log = []
    ps, cs = _master_sides(tmp_path, log)
    y = ps.start()
    cs.start()
    r = fly_external((ps.stages.function, ps.stages.context), (cs.stages.function, cs.stages.context), y,
                     cs.sample_in, cs.meas, cs.r, cs.u, RATE, delay, N / RATE, 1e9, 1e9, record=False)
    assert r is not None and r.kpis.samples == N
    assert _bits(log) == _bits(expected_fmus(flight_steps(RATE, delay, N)))


# --- the bridge's FMU world and controller

@pytest.mark.parametrize("delay", [0.0, 0.025])
def test_the_bridge_fmu_world_and_controller_pass_the_tables_points(delay, monkeypatch):
    """The bridge's world (plant and wind through the master's stages, its own sensors FMU) and its
    controller FMU on the bridge's endless timeline (its delay is 0; 25 ms as well): the sensors and
    the controller stepped at the table's points, the plant and wind FMUs at its intervals' ends."""
    from tedhr_fmu.mavlink_bridge.fmu_backends import FmuController, FmuWorld
    from tedhr_fmu.orchestrator.host.program import PlantStages
    from tedhr_fmu.references import make_reference
    monkeypatch.setattr(S, "BLOCK", 7)
    world, ctrl = FmuWorld(), FmuController("hc", rate=RATE)
    try:
        ref = make_reference("level")
        log = []

        def recorded(name, f):
            def call(t, h, *a):
                log.append((name, t, h))
                return f(t, h, *a)
            return call

        world._x_sens = recorded("sensors", world._x_sens)
        ctrl._io = {k: recorded("controller", f) for k, f in ctrl._io.items()}

        def advance(t0, t1):  # the plant and wind FMUs' times after each interval
            PlantStages.advance(world.stages, t0, t1)
            log.append(("plant", t0, t1, world.plant.fmu.getRealStatus(2), world.wind.fmu.getRealStatus(2)))
        world.stages.advance = advance

        class Sitl:  # the bridge's control side, armed from the start: measure, then the controller
            def start(self):
                ctrl.reset()

            def step(self, t, sample):
                meas = world.measure(t, sample)
                return ctrl.step(t, meas, ref.sample(t)), np.concatenate(meas), np.zeros(REFERENCE.size)

        tl = Timeline(world, Sitl(), RATE, delay)
        tl.start()
        for _ in range(15):
            tl.control()
            tl.advance()
        rows, want, t_wind = _endless_rows(delay, 7, 15), [], 0.0
        for e in range(len(rows)):
            if rows.advance[e]:
                tw, hw, tp, hp = rows.plant_th[e]
                t_wind = tw + hw if rows.plant_stage[e] == NEXT else t_wind
                want.append(("plant", float(rows.t0[e]), float(rows.t1[e]), tp + hp, t_wind))
            if rows.kind[e] == CONTROL and e < len(rows) - 1:  # CONTROL 15 not run yet
                ts, hs, _, _, tc, hc = (float(x) for x in rows.control_th[e])
                want += [("sensors", ts, hs), ("controller", tc, hc)]
        assert _bits(log) == _bits(want)
    finally:
        world.close()
        ctrl.close()
