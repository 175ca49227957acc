"""Monte-Carlo campaigns on real Dask clusters: LocalCluster, scheduler + worker processes,
resume after SIGKILL, determinism across worker counts, bad input."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tedhr_fmu.orchestrator.campaign import Flights, chunk_size, chunks, flight_seed, run_campaign
from tedhr_fmu.orchestrator.configs import parse_config

BIN = Path(sys.executable).parent
CONFIGS = [parse_config("fc-A"), parse_config("hc-B")]
SHORT = {"duration": 2.0}


def tedhr(*args, timeout=180):
    return subprocess.run([str(BIN / "tedhr"), *args], capture_output=True, text=True, timeout=timeout)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rows(path: Path) -> list[tuple]:
    with sqlite3.connect(path / "store.sqlite") as db:
        return db.execute("SELECT config, idx, seed, e_p, e_a, u_n, u_e, diverged FROM flights "
                          "ORDER BY config, idx").fetchall()


def kill_when_stored(proc: subprocess.Popen, out: Path, n: int, deadline: float = 180.0) -> None:
    """SIGKILL the campaign process (its session: the Dask workers too) once its store holds ``n`` flights."""
    try:
        end = time.time() + deadline
        while time.time() < end and proc.poll() is None:
            try:
                if (out / "store.sqlite").exists() and len(rows(out)) >= n:
                    break
            except sqlite3.OperationalError:  # the store being created
                pass
            time.sleep(0.05)
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:  # ended on its own (the assertions that follow say what it stored)
            pass
    finally:
        proc.wait(timeout=30)


@pytest.fixture(scope="module")
def reference_table(tmp_path_factory):
    """4 flights x 2 configurations on an embedded LocalCluster with 2 worker processes."""
    out = tmp_path_factory.mktemp("local2")
    table = run_campaign(CONFIGS, 4, 7, out, workers=2, overrides=SHORT, quiet=True)
    return table, out


def test_local_cluster_campaign(reference_table):
    table, out = reference_table
    assert set(table) == {"fc-A", "hc-B"}
    for t in table.values():
        assert t["runs"] == 4 and t["diverged"] == 0
        assert 0 < t["e_p"]["mean"] < 0.5 and t["e_p"]["std"] > 0  # seeds differ between flights
    for name in ("table.md", "table.csv", "table.json", "boxplots.png"):
        assert (out / name).stat().st_size > 0
    assert len(rows(out)) == 8
    assert "0.042" in (out / "table.md").read_text()  # the paper's FC-A e_p beside ours


def test_determinism_one_worker(reference_table, tmp_path):
    table, _ = reference_table
    assert run_campaign(CONFIGS, 4, 7, tmp_path, workers=1, overrides=SHORT, quiet=True) == table


@contextlib.contextmanager
def dask_processes(*worker_args: str):
    """A `dask scheduler` and a `dask worker` process (with ``worker_args``) on loopback: the address."""
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    sched = subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                              "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = subprocess.Popen([str(BIN / "dask"), "worker", addr, *worker_args, "--no-dashboard"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        yield addr
    finally:
        for p in (worker, sched):
            p.terminate()
        for p in (worker, sched):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def test_scheduler_and_worker_processes(reference_table, tmp_path):
    """A `dask scheduler` and a `dask worker` process on loopback give the identical table."""
    table, _ = reference_table
    with dask_processes("--nworkers", "2", "--nthreads", "1") as addr:
        r = tedhr("campaign", "--runs", "4", "--configs", "fc-A,hc-B", "--seed", "7", "--duration", "2",
                  "--scheduler", addr, "--out", str(tmp_path), "--json")
        assert r.returncode == 0, r.stderr
        # the campaign's warm start is not left on the user's cluster (a later worker would run it)
        from distributed import Client
        with Client(addr, timeout="10s") as c:
            plugins = c.run(lambda dask_worker: sorted(dask_worker.plugins))
        assert plugins and all("tedhr-warm-start" not in names for names in plugins.values()), plugins
    assert json.loads(r.stdout) == json.loads(json.dumps(table))


def test_fmu_flights_on_a_multithreaded_worker_give_the_core_table(reference_table, tmp_path):
    """A user's `dask worker` runs several tasks at once in threads (its default: one per core): through the
    FMUs each thread's flight gets a system of its own (orchestrator/host/cache.py), and the table is the
    in-process one. With one system per kind shared by the threads this campaign failed ("fmi2DoStep
    before fmi2ExitInitializationMode")."""
    table, _ = reference_table
    with dask_processes("--nworkers", "1", "--nthreads", "3") as addr:
        r = tedhr("campaign", "--runs", "4", "--configs", "fc-A,hc-B", "--seed", "7", "--duration", "2",
                  "--backend", "fmu", "--scheduler", addr, "--out", str(tmp_path), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == json.loads(json.dumps(table))


def test_resume_after_sigkill(tmp_path):
    """Kill the campaign with SIGKILL mid-way, rerun: same table as uninterrupted, each flight once."""
    args = ["campaign", "--runs", "30", "--configs", "fc-A,hc-B", "--seed", "3", "--duration", "4",
            "--workers", "2", "--quiet"]
    killed = tmp_path / "killed"
    proc = subprocess.Popen([str(BIN / "tedhr"), *args, "--out", str(killed)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    kill_when_stored(proc, killed, 3)
    partial = rows(killed)
    assert 3 <= len(partial) < 60, len(partial)
    r = tedhr(*args, "--out", str(killed))
    assert r.returncode == 0, r.stderr
    full = tedhr(*args, "--out", str(tmp_path / "full"))
    assert full.returncode == 0, full.stderr
    resumed = rows(killed)
    assert len(resumed) == 60 and len({(c, i) for c, i, *_ in resumed}) == 60
    assert resumed == rows(tmp_path / "full")
    assert set(partial) <= set(resumed)  # nothing stored before the kill was changed
    assert json.loads((killed / "table.json").read_text()) == json.loads((tmp_path / "full" / "table.json").read_text())


def test_chunks_give_the_one_by_one_rows(reference_table, tmp_path):
    """Issue 15: tasks of 3 flights (each configuration of 4 as a chunk of 3 and one of 1) on a real
    LocalCluster give the rows and the table of one flight per task (the reference: 8 flights on 2
    workers, chunk_size 1)."""
    table, ref_out = reference_table
    assert chunk_size(8, 2) == 1
    assert run_campaign(CONFIGS, 4, 7, tmp_path, workers=2, overrides=SHORT, quiet=True, chunk=3) == table
    assert rows(tmp_path) == rows(ref_out)


def test_chunks_cut_each_configuration_in_order():
    from tedhr_fmu.scenarios import Scenario
    a, b = (Flights(n, "hc", Scenario(), n) for n in ("hc-A", "hc-B"))
    todo = [(a, i) for i in (0, 1, 2, 3, 5, 8, 9)] + [(b, i) for i in range(3)]
    got = chunks(todo, 3)
    assert [(g.name, idx) for g, idx in got] == [("hc-A", [0, 1, 2]), ("hc-A", [3, 5, 8]), ("hc-A", [9]),
                                                  ("hc-B", [0, 1, 2])]
    assert [(g, i) for g, idx in chunks(todo, 1) for i in idx] == todo
    # the default: 8 flights per task for the default campaign on 2 workers, 1 for a small one
    assert chunk_size(2500, 2) == 8 and chunk_size(60, 2) == 7 and chunk_size(3, 2) == 1


_CHUNKED = """
import sys
from pathlib import Path
from tedhr_fmu.orchestrator.campaign import run_campaign
from tedhr_fmu.orchestrator.configs import parse_config
run_campaign([parse_config("hc-A")], 12, 5, Path(sys.argv[1]), workers=1, overrides={"duration": 30.0},
             quiet=True, chunk=int(sys.argv[2]))
"""


def test_kill_mid_chunk_and_resume(tmp_path):
    """Issue 15: all 12 flights in one task, the campaign killed (SIGKILL) once the store holds a flight:
    the flights done so far are stored (committed one by one, not at the end of the task), and the
    rerun completes the table of an uninterrupted campaign of one flight per task."""
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-c", _CHUNKED, str(killed), "12"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    kill_when_stored(proc, killed, 1)
    partial = rows(killed)
    assert 1 <= len(partial) < 12, len(partial)
    for out, chunk in ((killed, "12"), (tmp_path / "full", "1")):
        r = subprocess.run([sys.executable, "-c", _CHUNKED, str(out), chunk], capture_output=True, text=True,
                           timeout=300)
        assert r.returncode == 0, r.stderr
    resumed = rows(killed)
    assert len(resumed) == 12 and resumed == rows(tmp_path / "full")
    assert set(partial) <= set(resumed)
    assert json.loads((killed / "table.json").read_text()) == json.loads((tmp_path / "full" / "table.json").read_text())


def test_seeds_are_deterministic_and_distinct():
    assert flight_seed(1, "fc-A", 0) == flight_seed(1, "fc-A", 0)
    seeds = {flight_seed(1, c, i) for c in ("fc-A", "hc-A") for i in range(100)}
    assert len(seeds) == 200
    assert flight_seed(2, "fc-A", 0) != flight_seed(1, "fc-A", 0)


def test_bad_input_is_refused_and_store_survives(tmp_path):
    r = tedhr("campaign", "--configs", "pid-A", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "bad configuration 'pid-A'" in r.stderr
    r = tedhr("campaign", "--runs", "0", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "at least one flight" in r.stderr
    r = tedhr("campaign", "--configs", "fc-nosuch", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "unknown scenario 'nosuch'" in r.stderr
    port = free_port()
    r = tedhr("campaign", "--runs", "1", "--configs", "fc-A", "--scheduler", f"tcp://127.0.0.1:{port}",
              "--out", str(tmp_path / "y"), timeout=120)
    assert r.returncode == 2 and "cannot reach the Dask scheduler" in r.stderr
    # a changed configuration under the same name is refused; stored flights stay as they were
    ok = tedhr("campaign", "--runs", "2", "--configs", "fc-A", "--duration", "1", "--workers", "1",
               "--out", str(tmp_path / "z"), "--quiet")
    assert ok.returncode == 0, ok.stderr
    before = rows(tmp_path / "z")
    r = tedhr("campaign", "--runs", "2", "--configs", "fc-A", "--duration", "2", "--workers", "1",
              "--out", str(tmp_path / "z"), "--quiet")
    assert r.returncode == 2 and "different settings" in r.stderr
    assert "(scenario.timing.duration: 1.0 -> 2.0)" in r.stderr  # only what changed
    assert rows(tmp_path / "z") == before


def test_fmu_backend_gives_the_core_table(reference_table, tmp_path):
    """Through the FMUs (each worker instantiates them once and resets them between flights) the
    campaign table is the in-process one, number for number."""
    table, _ = reference_table
    assert run_campaign(CONFIGS, 4, 7, tmp_path, workers=2, backend="fmu", overrides=SHORT, quiet=True) == table


def test_resume_refuses_a_changed_vehicle_and_names_the_change(tmp_path):
    """Issue 13 item 4: a rerun with another [vehicle] mass under the same configuration name was
    accepted and its flights averaged with the earlier ones; the refusal named 'scenario' for any change."""
    from tedhr_fmu.orchestrator.store import StoreError
    toml = tmp_path / "my.toml"
    toml.write_text('[reference]\nattitude = "level"\nradius = 0.0\n[vehicle]\nmass = 3.5\n')
    cfg = [parse_config(f"hc-{toml}")]
    out = tmp_path / "c"
    run_campaign(cfg, 2, 1, out, workers=1, overrides={"duration": 1.0}, quiet=True)
    before = rows(out)
    toml.write_text('[reference]\nattitude = "level"\nradius = 0.0\n[vehicle]\nmass = 4.0\n')
    with pytest.raises(StoreError) as exc:
        run_campaign(cfg, 3, 1, out, workers=1, overrides={"duration": 1.0}, quiet=True)
    msg = str(exc.value)
    assert "scenario.vehicle.mass: 3.5 -> 4.0" in msg
    assert msg.count("->") == 1, msg  # exactly what changed, nothing else
    assert rows(out) == before
    # the same for a timing, sensor or kpi value: each named by its section
    toml.write_text('[reference]\nattitude = "level"\nradius = 0.0\n[vehicle]\nmass = 3.5\n'
                    '[sensors]\nenabled = false\n[kpi]\ndiverge_distance = 2.0\n')
    with pytest.raises(StoreError) as exc:
        run_campaign(cfg, 3, 1, out, workers=1, overrides={"duration": 1.0}, quiet=True)
    assert "scenario.sensors.enabled: True -> False" in str(exc.value)
    assert "scenario.kpi.diverge_distance: 5.0 -> 2.0" in str(exc.value)
    assert str(exc.value).count("->") == 2


def test_fingerprint_covers_every_scenario_field():
    """The fingerprint is the whole scenario, built from the dataclasses: every field of every
    section is in it (a new section or field is covered without a hand-kept list)."""
    from dataclasses import fields

    from tedhr_fmu.orchestrator.run import _scenario_dict
    from tedhr_fmu.scenarios import Scenario
    sc = Scenario()
    d = _scenario_dict(sc)
    for f in fields(sc):
        assert f.name in d
        section = getattr(sc, f.name)
        if hasattr(section, "__dataclass_fields__"):
            assert set(d[f.name]) == {g.name for g in fields(section)}, f.name
    assert Scenario.from_dict({k: v for k, v in d.items()}) == sc  # the record round-trips


def test_bad_out_and_bad_values_are_messages_before_any_flight(tmp_path, capsys):
    """Before: tracebacks for --out a file (FileExistsError) and for a string duration on the Dask
    workers (TypeError); now refused on the client, before a cluster starts or a store is made."""
    from tedhr_fmu.orchestrator.cli import main
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["campaign", "--runs", "1", "--configs", "fc-A", "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert "cannot create the campaign folder" in err and "Traceback" not in err
    toml = tmp_path / "s.toml"
    toml.write_text('[timing]\nduration = "1"\n')
    out = tmp_path / "c"
    assert main(["campaign", "--runs", "1", "--configs", f"hc-{toml}", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "duration = '1' is a string" in err and "Traceback" not in err
    assert not out.exists()  # nothing submitted, nothing stored
    assert main(["campaign", "--runs", "1", "--configs", "fc-A", "--duration", "1e6", "--out", str(out)]) == 2
    assert "duration = 1000000.0" in capsys.readouterr().err and not out.exists()
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    with sqlite3.connect(foreign / "store.sqlite") as db:
        db.execute("CREATE TABLE photos (id INTEGER)")
    assert main(["campaign", "--runs", "1", "--configs", "fc-A", "--out", str(foreign)]) == 2
    assert "not a usable campaign store" in capsys.readouterr().err


def test_a_workers_kpis_reach_the_client_as_json_numbers():
    """What fly_chunk sends as an event: numpy scalars among the KPIs become the same Python numbers;
    anything else that JSON cannot hold is refused with its type named."""
    import json

    import numpy as np
    import pytest

    from tedhr_fmu.orchestrator.worker import _scalar
    text = json.dumps({"n": np.int64(3), "x": np.float32(0.5), "ok": np.bool_(True)}, default=_scalar)
    assert json.loads(text) == {"n": 3, "x": 0.5, "ok": True}
    with pytest.raises(TypeError, match="set"):
        json.dumps({"bad": {1}}, default=_scalar)


def test_the_spread_of_equal_flights_is_zero():
    """The table's std is numpy's (ddof 1) of the values shifted by the first: the same spread to rounding,
    and exactly 0 for equal values (500 equal flights of a noiseless configuration), where the unshifted
    formula leaves the mean's rounding error (numpy 2.x here: 3.5e-18 for 0.01114...)."""
    from tedhr_fmu.orchestrator.campaign import summarise
    row = {"e_a": 0.3691, "u_n": 4359.1, "u_e": 0.0845, "diverged": 0, "diverged_at": None,
           "diverged_cause": None, "samples": 6000}
    equal = [dict(row, e_p=0.011139999999999999)] * 500
    s = summarise(equal)
    assert all(s[k]["std"] == 0.0 for k in ("e_p", "e_a", "u_n", "u_e"))
    vals = np.random.default_rng(3).normal(0.05, 0.002, 500)
    s = summarise([dict(row, e_p=float(v)) for v in vals])
    assert math.isclose(s["e_p"]["std"], vals.std(ddof=1), rel_tol=1e-12)
    assert s["e_p"]["mean"] == vals.mean()
