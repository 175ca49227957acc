"""``tedhr sweep``: the grammar, the Wilson interval against scipy, a 1-D sweep against the
campaign, resume after SIGKILL of a real process, a changed spec refused, the figures written.
Flights run on a real Dask LocalCluster (one worker process, shared through --scheduler)."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from tedhr_fmu.profiles import load_profile  # noqa: E402

from tedhr_fmu.orchestrator.campaign import flight_seed, run_campaign
from tedhr_fmu.orchestrator.configs import parse_config
from tedhr_fmu.orchestrator.run import fly
from tedhr_fmu.orchestrator.scenarios import load_scenario
from tedhr_fmu.orchestrator.store import StoreError
from tedhr_fmu.orchestrator.sweep import STUDIES, run_sweep, wilson_interval
from tedhr_fmu.params import parameter_bound
from tedhr_fmu.sweepspec import SweepError, cell, cell_label, check_axes, grid, parse_param, parse_values

BIN = Path(sys.executable).parent
PNG = b"\x89PNG\r\n\x1a\n"
W20 = parameter_bound("WindParams", "w20").text()  # "[0, 30] m/s": the message quotes the bounds table
DELAY = parameter_bound("TimingParams", "delay").text()


def tedhr(*args, timeout=300):
    return subprocess.run([str(BIN / "tedhr"), *args], capture_output=True, text=True, timeout=timeout)


def rows(path: Path, config: str | None = None) -> list[tuple]:
    with sqlite3.connect(path / "store.sqlite") as db:
        q = "SELECT config, idx, seed, e_p, e_a, u_n, u_e, diverged, diverged_at FROM flights"
        args: tuple = ()
        if config is not None:
            q += " WHERE config = ?"
            args = (config,)
        return db.execute(q + " ORDER BY config, idx", args).fetchall()


def stored(path: Path) -> int:
    """Flights in a store another process is writing (0 while it is being created)."""
    if not (path / "store.sqlite").exists():
        return 0
    try:
        return len(rows(path))
    except sqlite3.OperationalError:
        return 0


def wait_until(condition, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            return False
        time.sleep(0.05)
    return True


@pytest.fixture(scope="module")
def scheduler():
    """One real LocalCluster (a worker process) that every in-process sweep and campaign here uses."""
    from dask.distributed import LocalCluster
    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None)
    yield cluster.scheduler_address
    cluster.close()


# ---- grammar -----------------------------------------------------------------------------------

def test_grammar_ranges_lists_and_grid():
    assert parse_values("wind.w20", "0:10:3") == (0.0, 5.0, 10.0)
    assert parse_values("wind.w20", "0:1:11")[3] == 0.3  # no last-bit noise in the names
    assert parse_values("wind.w20", "4:4:1") == (4.0,)
    assert parse_values("x", "log:0.1:10:3") == pytest.approx((0.1, 1.0, 10.0), rel=1e-12)
    assert parse_values("x", "1,2.5,-3e-2") == (1, 2.5, -0.03)
    assert parse_values("x", "paper,quadratic") == ("paper", "quadratic")
    assert parse_values("x", "true,false") == (True, False)
    axes = [parse_param("wind.w20=0:10:2"), parse_param("wind.gust_scale=0,1,2")]
    cells = grid(axes)
    assert len(cells) == 6 and cells[1] == {"wind.w20": 0.0, "wind.gust_scale": 1}
    assert cell_label(cells[-1]) == "wind.w20=10,wind.gust_scale=2"
    # within bounds; each value as the scenario holds it, so 5 and 5.0 are one spec
    assert check_axes([parse_param("wind.w20=5,10"), parse_param("vehicle.drag_law=paper")], load_scenario("B")) \
        == check_axes([parse_param("wind.w20=5.0,10.0"), parse_param("vehicle.drag_law=paper")], load_scenario("B"))
    with pytest.raises(SweepError, match="two values are the same number"):
        check_axes([parse_param("wind.w20=5,5.0")], load_scenario("B"))


@pytest.mark.parametrize("param, message", [
    ("wind.w20=ten", f"--param wind.w20 = 'ten' is a string; allowed a number in {W20}"),
    ("wind.w20=0:40:3", f"--param wind.w20 = 40.0 is out of range; allowed {W20}"),
    ("wind.w20=0:10", "a range is lo:hi:n"),
    ("wind.w20=0:10:0", "allowed an integer in [1, 200]"),
    ("wind.w20=0:ten:3", "hi 'ten' is not a number"),
    ("wind.w20=log:0:10:3", "a log range needs lo > 0"),
    ("wind.w20=1,1", "a value appears twice"),
    ("wind.w20=", "no values"),
    ("wind.w20=1,,2", "an empty item"),
    ("w20=1", "unknown key; allowed <section>.<field>"),
    ("wind.speed=1", "wind has no parameter 'speed'"),
    ("wind.gust_amplitude=1,2", "a vector; sweep one component (wind.gust_amplitude[0]) or its scale wind.gust_scale"),
    ("vehicle.drag_law=paper,cubic", "drag_law = 'cubic'; allowed one of 'paper', 'quadratic'"),
    ("timing.delay=-0.01,0", f"delay = -0.01 is out of range; allowed {DELAY}"),
    ("wind.gust_scale=20", "out of range; allowed components in [-30, 30] m/s"),  # B's gust x 20 = 40 m/s
    ("mismatch.mass=0,1", "mismatch.mass = 0 is not allowed; allowed a number in (0, 10]"),
    ("sensors.noise_scale=fast", "sensors.noise_scale = 'fast' is not allowed"),
    ("fc.q_att=1", f"--param fc.q_att = 1 is out of range; allowed {parameter_bound('FCGains', 'q_att').text()}"),
])
def test_grammar_bad_specs_are_refused_naming_key_and_allowed_values(param, message):
    with pytest.raises(SweepError) as exc:
        check_axes([parse_param(param)], load_scenario("B"))
    assert message in str(exc.value)
    assert str(exc.value).startswith("--param ")


def test_grammar_repeated_key_and_combined_bounds():
    with pytest.raises(SweepError, match="more than once"):
        check_axes([parse_param("wind.w20=1"), parse_param("wind.w20=2")], load_scenario("B"))
    # each value alone is fine, the combination (plant mass 90 kg x 1.2 = 108 kg) is not
    with pytest.raises(SweepError, match=r"mismatch.mass: mass = 108.0 is out of range; allowed \(0, 100\] kg"):
        check_axes([parse_param("vehicle.mass=90"), parse_param("mismatch.mass=1.2")], load_scenario("B"))


def test_derived_keys_change_plant_and_model_as_documented():
    b = load_scenario("B")
    sc, model = cell(b, {"wind.gust_scale": 2.0, "sensors.noise_scale": 3.0})
    assert model is None and sc.wind.gust_amplitude == (4.0, 4.0, 2.0)
    assert sc.sensors.var_p == pytest.approx(tuple(9 * v for v in b.sensors.var_p), rel=1e-12)
    assert sc.sensors.std() == pytest.approx(3 * b.sensors.std(), rel=1e-12)
    sc, model = cell(b, {"mismatch.mass": 1.1, "vehicle.mass": 4.0, "mismatch.inertia": 0.5})
    assert model.mass == 4.0 and sc.vehicle.mass == pytest.approx(4.4)
    assert model.inertia == b.vehicle.inertia and sc.vehicle.inertia[0] == pytest.approx(0.5 * b.vehicle.inertia[0])
    sc, _ = cell(b, {"vehicle.drag_law": "quadratic", "vehicle.drag_coefficient": 1.5, "wind.gust_amplitude[2]": -1})
    assert (sc.vehicle.drag_law, sc.vehicle.drag_coefficient, sc.wind.gust_amplitude) == ("quadratic", 1.5, (2, 2, -1))
    # the controller really flies on its model: a heavier plant changes the flight, k = 1 does not
    short = replace(b, timing=b.timing.replace(duration=3.0)).with_seed(7)
    plain = fly("hc", short).kpis.to_dict()
    same, m1 = cell(short, {"mismatch.mass": 1.0})
    assert fly("hc", same, model=m1).kpis.to_dict() == plain
    heavy, m2 = cell(short, {"mismatch.mass": 1.3})
    assert fly("hc", heavy, model=m2).kpis.e_p != plain["e_p"]


def test_builtin_study_is_valid():
    for part in STUDIES["paper-robustness"]["parts"].values():
        check_axes([parse_param(p) for p in part["params"]], load_scenario(part["scenario"]))


# ---- confidence interval -----------------------------------------------------------------------

@pytest.mark.parametrize("k, n", [(0, 2), (0, 10), (3, 10), (7, 20), (20, 20), (1, 500), (250, 500)])
def test_wilson_interval_matches_scipy(k, n):
    from scipy.stats import binomtest
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert wilson_interval(k, n) == pytest.approx((ci.low, ci.high), abs=1e-12)


def test_wilson_interval_holds_the_proportion():
    """0 of n and n of n: the ends are exactly 0 and 1 (rounding once put 0 of 10's lower end at 2.8e-17,
    above the rate, and the atlas's error bars failed as negative)."""
    for n in range(1, 301):
        for k in range(n + 1):
            lo, hi = wilson_interval(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0, (k, n, lo, hi)
        assert wilson_interval(0, n)[0] == 0.0 and wilson_interval(n, n)[1] == 1.0


def test_wilson_interval_refuses_impossible_counts():
    with pytest.raises(ValueError, match="0 <= k <= n"):
        wilson_interval(3, 2)


# ---- runner --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def one_d(scheduler, tmp_path_factory):
    """A 1-D sweep over w20 through scenario B's 10 m/s, and the campaign of fc-B and hc-B."""
    sweep_dir, camp_dir = tmp_path_factory.mktemp("sweep1d"), tmp_path_factory.mktemp("campaign")
    common = dict(scheduler=scheduler, backend="core", quiet=True)
    atlas = run_sweep("B", ["fc", "hc"], [parse_param("wind.w20=5,10")], 3, 5, sweep_dir, duration=3.0, **common)
    table = run_campaign([parse_config("fc-B"), parse_config("hc-B")], 3, 5, camp_dir, overrides={"duration": 3.0},
                         **common)
    return atlas, sweep_dir, table, camp_dir


def test_one_d_sweep_reproduces_the_campaign_cell_exactly(one_d):
    atlas, sweep_dir, table, camp_dir = one_d
    cell_b = next(c for c in atlas["cells"] if c["cell"] == {"wind.w20": 10.0})
    for ctrl in ("fc", "hc"):
        stats = cell_b["controllers"][ctrl]
        assert stats["campaign"] == table[f"{ctrl}-B"]  # the campaign's numbers, bit for bit
        swept = [r[1:] for r in rows(sweep_dir, stats["config"])]
        assert swept == [r[1:] for r in rows(camp_dir, f"{ctrl}-B")] and len(swept) == 3
        assert [r[1] for r in swept] == [flight_seed(5, f"{ctrl}-B", i) for i in range(3)]
        # the other cell flies the same seeds (common random numbers) in another wind: other numbers
        other = next(c for c in atlas["cells"] if c["cell"] == {"wind.w20": 5.0})["controllers"][ctrl]
        assert [r[2] for r in rows(sweep_dir, other["config"])] == [r[1] for r in swept]
        assert other["e_p"]["median"] != stats["e_p"]["median"]
    assert cell_b["feasibility_margin_min"] > 0 and atlas["base"] == {"wind.w20": 10.0}
    # the campaign's fingerprint is the one it had before it shared its machinery (old stores resume);
    # a cell's adds the name its seeds come from
    with sqlite3.connect(camp_dir / "store.sqlite") as db:
        fp = json.loads(db.execute("SELECT fingerprint FROM configs WHERE name = 'hc-B'").fetchone()[0])
    assert set(fp) == {"controller", "backend", "version", "campaign_seed", "scenario", "profile"}
    with sqlite3.connect(sweep_dir / "store.sqlite") as db:
        fp_cell = json.loads(db.execute("SELECT fingerprint FROM configs WHERE name = ?",
                                        (cell_b["controllers"]["hc"]["config"],)).fetchone()[0])
    assert fp_cell == {**fp, "seed_name": "hc-B"}
    with open(sweep_dir / "atlas.csv") as f:
        lines = f.read().splitlines()
    assert lines[0].startswith("wind.w20,controller,runs,diverged,divergence_rate,ci_low,ci_high") and len(lines) == 5
    assert json.loads((sweep_dir / "atlas.json").read_text()) == json.loads(json.dumps(atlas))
    png = sweep_dir / "atlas_lines.png"
    assert png.read_bytes()[:8] == PNG and png.stat().st_size > 10_000


def test_a_changed_spec_under_the_same_folder_is_refused(one_d, scheduler):
    _, sweep_dir, _, _ = one_d
    before = rows(sweep_dir)
    changed = r"axes\.wind\.w20: \[5\.0, 10\.0\] -> \[5\.0, 10\.0, 15\.0\]\); use a new --out folder"
    with pytest.raises(StoreError, match=r"configuration 'sweep' .*" + changed):
        run_sweep("B", ["fc", "hc"], [parse_param("wind.w20=5,10,15")], 3, 5, sweep_dir, duration=3.0,
                  scheduler=scheduler, backend="core", quiet=True)
    with pytest.raises(StoreError, match="controllers"):
        run_sweep("B", ["hc"], [parse_param("wind.w20=5,10")], 3, 5, sweep_dir, duration=3.0,
                  scheduler=scheduler, backend="core", quiet=True)
    assert rows(sweep_dir) == before  # nothing flown, nothing changed
    r = tedhr("sweep", "--scenario", "B", "--param", "wind.w20=5,10,15", "--runs", "3", "--seed", "5",
              "--duration", "3", "--backend", "core", "--scheduler", scheduler, "--out", str(sweep_dir))
    assert r.returncode == 2 and "tedhr sweep: error:" in r.stderr and "Traceback" not in r.stderr


def test_mismatch_and_words_on_a_grid_fly_what_the_cell_says(scheduler, tmp_path):
    """A grid of a word axis (drag law) and a model mismatch, flown on the Dask worker: each stored
    flight equals the same cell flown here in process (plant scaled, controller on its model)."""
    axes = [parse_param("vehicle.drag_law=paper,quadratic"), parse_param("mismatch.mass=1,1.3")]
    atlas = run_sweep("B", ["hc"], axes, 1, 4, tmp_path, scheduler=scheduler, backend="core", duration=2.0,
                      quiet=True)
    sc_b = load_scenario("B", load_profile())  # the sweep's default profile
    base = replace(sc_b, timing=sc_b.timing.replace(duration=2.0))
    seed = flight_seed(4, "hc-B", 0)
    e_p = {}
    for c in atlas["cells"]:
        plant, model = cell(base, c["cell"])
        here = fly("hc", plant.with_seed(seed), model=model).kpis.to_dict()
        stored = rows(tmp_path, c["controllers"]["hc"]["config"])
        assert stored[0][2] == seed and stored[0][3] == here["e_p"]
        e_p[tuple(c["cell"].values())] = here["e_p"]
    assert len(set(e_p.values())) == 4  # drag law and mismatch each change the flight
    assert (tmp_path / "atlas_heatmaps.png").read_bytes()[:8] == PNG


def test_option_conflicts_are_refused_before_any_flight(tmp_path, capsys):
    from tedhr_fmu.orchestrator.cli import main
    assert main(["sweep", "--study", "paper-robustness", "--param", "wind.w20=1", "--out", str(tmp_path / "s")]) == 2
    assert "give either --study or --scenario/--controllers/--param" in capsys.readouterr().err
    assert main(["sweep", "--param", "mismatch.mass=1.1", "--backend", "fmu", "--out", str(tmp_path / "m")]) == 2
    assert "a mismatch key flies the controller on a model other than the plant: use --backend core" \
        in capsys.readouterr().err
    assert main(["sweep", "--controllers", "fc,lqr", "--param", "wind.w20=1", "--out", str(tmp_path / "c")]) == 2
    assert "give distinct names among fc, hc, hcplus" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_bad_param_on_the_command_line_is_a_message_before_anything(tmp_path):
    out = tmp_path / "never"
    r = tedhr("sweep", "--scenario", "B", "--controllers", "fc,hc", "--param", "wind.w20=ten", "--runs", "2",
              "--backend", "core", "--workers", "2", "--out", str(out), "--json")
    assert r.returncode == 2 and r.stdout == ""
    assert f"tedhr sweep: error: --param wind.w20 = 'ten' is a string; allowed a number in {W20}" in r.stderr
    assert "Traceback" not in r.stderr
    assert not out.exists()


def test_resume_after_sigkill_gives_the_same_atlas(scheduler, tmp_path):
    """Kill a real `tedhr sweep` (its own LocalCluster) with SIGKILL mid-way, rerun: the uninterrupted atlas."""
    params = ["--param", "wind.w20=5,10", "--param", "wind.gust_scale=0,1"]
    args = ["sweep", "--scenario", "B", "--controllers", "hc", *params, "--runs", "5", "--seed", "2",
            "--duration", "30", "--backend", "core", "--quiet"]
    killed = tmp_path / "killed"
    proc = subprocess.Popen([str(BIN / "tedhr"), *args, "--workers", "1", "--out", str(killed)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:  # a condition with a generous deadline, never a fixed sleep: the first flight stored
        assert wait_until(lambda: proc.poll() is not None or stored(killed) >= 1, 240), "no flight in 240 s"
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    partial = rows(killed)
    assert 1 <= len(partial) < 20, len(partial)
    assert not (killed / "atlas.json").exists()
    axes = [parse_param("wind.w20=5,10"), parse_param("wind.gust_scale=0,1")]
    common = dict(duration=30.0, scheduler=scheduler, backend="core", quiet=True)
    resumed = run_sweep("B", ["hc"], axes, 5, 2, killed, **common)
    full = run_sweep("B", ["hc"], axes, 5, 2, tmp_path / "full", **common)
    assert resumed == full
    assert json.loads((killed / "atlas.json").read_text()) == json.loads((tmp_path / "full" / "atlas.json").read_text())
    assert rows(killed) == rows(tmp_path / "full") and len(rows(killed)) == 20
    assert set(partial) <= set(rows(killed))  # nothing stored before the kill was changed
    png = killed / "atlas_heatmaps.png"
    assert png.read_bytes()[:8] == PNG and png.stat().st_size > 20_000
