"""The campaign store: concurrent fresh stores from real processes, foreign and damaged SQLite
files, legacy stores, and a folder that cannot hold a store."""

from __future__ import annotations

import multiprocessing as mp
import os
import sqlite3
from pathlib import Path

import pytest

from tedhr_fmu.orchestrator.store import Store, StoreError, differences

FLIGHT = {"e_p": 0.01, "e_a": 0.5, "u_n": 4000.0, "u_e": 0.1, "diverged": False, "samples": 100}


def _open(path: str, barrier, queue) -> None:
    barrier.wait()
    try:
        s = Store(Path(path))
        s.register("hc-A", {"controller": "hc"})
        s.close()
        queue.put("ok")
    except Exception as exc:  # reported to the parent, which asserts on it
        queue.put(f"{type(exc).__name__}: {exc}")


def test_concurrent_fresh_stores_all_open(tmp_path):
    """Four processes open one fresh store at the same instant, 60 times. Before: about 1 in 45
    opens failed ("database is locked" reported as an unusable store, or a UNIQUE constraint from
    two registrations racing), so 240 opens all succeeding had a chance below 0.5 %."""
    ctx = mp.get_context("fork")
    bad = []
    for r in range(60):
        barrier, queue = ctx.Barrier(4), ctx.Queue()
        path = str(tmp_path / f"c{r}" / "store.sqlite")
        procs = [ctx.Process(target=_open, args=(path, barrier, queue)) for _ in range(4)]
        for p in procs:
            p.start()
        results = [queue.get(timeout=120) for _ in procs]
        for p in procs:
            p.join(timeout=60)
        bad += [x for x in results if x != "ok"]
    assert bad == []


def test_foreign_sqlite_file_is_refused_and_left_alone(tmp_path):
    path = tmp_path / "store.sqlite"
    with sqlite3.connect(path) as db:
        db.execute("CREATE TABLE photos (id INTEGER)")
    before = path.read_bytes()
    with pytest.raises(StoreError, match="not a usable campaign store.*something else.*photos"):
        Store(path)
    assert path.read_bytes() == before  # no tables of ours added to someone else's database


def test_not_a_database_is_refused(tmp_path):
    path = tmp_path / "store.sqlite"
    path.write_text("hello, not SQLite " * 100)
    with pytest.raises(StoreError, match="not a usable campaign store"):
        Store(path)


def _store(path: Path, flights: int) -> Store:
    s = Store(path)
    s.register("hc-A", {"controller": "hc"})
    for i in range(flights):
        s.add("hc-A", i, i, FLIGHT, 1.0)
    return s


def test_damaged_page_is_refused(tmp_path):
    path = tmp_path / "store.sqlite"
    s = _store(path, 400)
    s.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    s.close()
    data = bytearray(path.read_bytes())
    page = 4096
    assert len(data) > 3 * page
    data[-page:] = b"\xff" * page  # scribble over the last b-tree page
    path.write_bytes(bytes(data))
    with pytest.raises(StoreError, match="not a usable campaign store"):
        Store(path)


def test_store_reopens_with_its_rows_and_legacy_stores_open(tmp_path):
    path = tmp_path / "store.sqlite"
    _store(path, 1).close()
    s = Store(path)
    assert s.done("hc-A") == {0}
    s.db.execute("PRAGMA application_id = 0")  # as written before stores carried the id
    s.db.commit()
    s.close()
    assert Store(path).done("hc-A") == {0}


def test_out_below_a_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(StoreError, match="cannot create the campaign folder"):
        Store(f / "store.sqlite")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes anywhere")
def test_unwritable_folder(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(StoreError, match="cannot create the campaign folder"):
            Store(ro / "sub" / "store.sqlite")
    finally:
        ro.chmod(0o700)


def test_differences_names_each_changed_leaf():
    old = {"scenario": {"vehicle": {"mass": 3.5, "c_f": 1.0}, "timing": {"duration": 1.0}}, "version": "1"}
    new = {"scenario": {"vehicle": {"mass": 4.0, "c_f": 1.0}, "timing": {"duration": 1.0}, "fc": {"q_p": 1}},
           "version": "1"}
    assert differences(old, new) == ["scenario.fc added", "scenario.vehicle.mass: 3.5 -> 4.0"]
    assert differences(old, old) == []
