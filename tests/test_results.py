"""Result files and folders: modes honour the umask, writes go through symlinks, standard JSON,
a results folder appears whole (a SIGKILLed writer leaves only a recognisable hidden folder)."""

from __future__ import annotations

import json
import math
import os
import signal
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tedhr_fmu.orchestrator.results import ResultsFolderError, atomic_write, file_name, staged_folder, write_json


@pytest.fixture
def umask():
    old = os.umask(0o022)
    yield lambda m: os.umask(m)
    os.umask(old)


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_new_files_honour_the_umask(tmp_path, umask, mask, mode):
    """Before: every result file was 0600, the mode of the temporary file."""
    umask(mask)
    p = tmp_path / "kpis.json"
    write_json(p, {"a": 1})
    assert stat.S_IMODE(p.stat().st_mode) == mode
    ref = tmp_path / "plain"
    ref.write_text("x")  # what a plain open() gives, the independent truth
    assert stat.S_IMODE(ref.stat().st_mode) == mode


def test_replaced_file_keeps_its_mode(tmp_path, umask):
    p = tmp_path / "table.md"
    p.write_text("old")
    p.chmod(0o640)
    atomic_write(p, lambda f: f.write("new"))
    assert p.read_text() == "new" and stat.S_IMODE(p.stat().st_mode) == 0o640


def test_writes_go_through_symlinks(tmp_path):
    """Before: the link was replaced by a regular file and the target kept its old content."""
    target_dir = tmp_path / "real"
    target_dir.mkdir()
    target = target_dir / "kpis.json"
    target.write_text("{}")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    write_json(link, {"e_p": 0.5})
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert json.loads(target.read_text()) == {"e_p": 0.5}
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_json_is_standard_non_finite_becomes_null(tmp_path):
    p = tmp_path / "k.json"
    write_json(p, {"x": {"e_p": math.nan, "u_n": math.inf, "ok": 1.5, "v": [math.nan, 2.0]}})

    def refuse(c):
        raise ValueError(c)
    data = json.loads(p.read_text(), parse_constant=refuse)  # NaN / Infinity would raise here
    assert data == {"x": {"e_p": None, "u_n": None, "ok": 1.5, "v": [None, 2.0]}}


def test_file_names_stay_inside_the_folder():
    for name in ("hc-/tmp/evil/x.toml", "hc-../../x", "../x", ".hidden", "fc-A"):
        f = file_name(name)
        assert "/" not in f and not f.startswith(".") and ".." not in f
    assert file_name("fc-A") == "fc-A" and file_name("hcplus-C") == "hcplus-C"


def test_staged_folder_replaces_a_reused_folder_whole(tmp_path):
    out = tmp_path / "out"
    with staged_folder(out, "run.json") as d:
        (d / "fc-A.csv").write_text("1")
        (d / "run.json").write_text("{}")
    with staged_folder(out, "run.json") as d:
        (d / "hc-B.csv").write_text("2")
        (d / "run.json").write_text("{}")
    assert sorted(p.name for p in out.iterdir()) == ["hc-B.csv", "run.json"]  # no stale fc-A.csv
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_staged_folder_failure_keeps_the_old_folder(tmp_path):
    out = tmp_path / "out"
    with staged_folder(out, "run.json") as d:
        (d / "run.json").write_text("old")
    with pytest.raises(RuntimeError):
        with staged_folder(out, "run.json") as d:
            (d / "run.json").write_text("new")
            raise RuntimeError("flight failed")
    assert (out / "run.json").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_staged_folder_refuses_what_is_not_a_results_folder(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ResultsFolderError, match="is a file"):
        with staged_folder(f, "run.json"):
            pass
    home = tmp_path / "home"
    home.mkdir()
    (home / "thesis.tex").write_text("precious")
    with pytest.raises(ResultsFolderError, match="folder of other files"):
        with staged_folder(home, "run.json"):
            pass
    assert (home / "thesis.tex").read_text() == "precious"


WRITER = """
import sys
from pathlib import Path
from tedhr_fmu.orchestrator.results import staged_folder, write_json
with staged_folder(Path(sys.argv[1]), "run.json") as d:
    write_json(d / "fc-A.csv", [1, 2])
    print("ready", flush=True)
    sys.stdin.read()  # until killed
"""


def test_sigkill_leaves_a_recognisable_hidden_folder_swept_next_time(tmp_path):
    """Before: a killed `tedhr run` left CSVs without kpis.json/run.json and hidden .tmp files in --out."""
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(out)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, cwd=Path(__file__).resolve().parents[1])
    try:
        assert proc.stdout.readline().strip() == "ready"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert not out.exists()  # nothing half-written under the name
    left = [p.name for p in tmp_path.iterdir()]
    assert left == [f".out.part-{proc.pid}"]
    with staged_folder(out, "run.json") as d:
        (d / "run.json").write_text("{}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # the dead run's folder swept


TABLE_WRITER = """
import sys
from pathlib import Path
from tedhr_fmu.orchestrator.results import atomic_write
def write(f):
    f.write("half a table")
    f.flush()
    print("ready", flush=True)
    sys.stdin.read()  # until killed
atomic_write(Path(sys.argv[1]) / "table.md", write)
"""


def test_sigkilled_atomic_write_leaves_a_temporary_that_is_swept(tmp_path):
    """A campaign killed while writing its table left a hidden .tmp file for good."""
    from tedhr_fmu.orchestrator.results import sweep_temporaries
    proc = subprocess.Popen([sys.executable, "-c", TABLE_WRITER, str(tmp_path)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, cwd=Path(__file__).resolve().parents[1])
    try:
        assert proc.stdout.readline().strip() == "ready"
        mine = tmp_path / f".table.md.{os.getpid()}-x.tmp"  # a live writer's (this process) is kept
        mine.write_text("in progress")
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    left = [p.name for p in tmp_path.iterdir()]
    assert not (tmp_path / "table.md").exists() and len(left) == 2
    removed = sweep_temporaries(tmp_path)
    assert [p.name for p in removed] == [n for n in left if n != mine.name]
    assert [p.name for p in tmp_path.iterdir()] == [mine.name]


def test_series_csv_holds_every_value_exactly(tmp_path):
    """write_series_csv: a header of the column names, then one row per sample whose values read back as
    the same doubles (the shortest round-trip decimals; before, %.10g roundings), NaN as nan and
    infinities as inf/-inf; one row, one column and no rows keep their shape."""
    from tedhr_fmu.orchestrator.results import write_series_csv
    rng = np.random.default_rng(3)
    table = rng.standard_normal((1300, 7)) * np.logspace(-300, 300, 7)  # every exponent range, 3 blocks
    table[5, 2], table[6, 0], table[6, 6], table[9, 1] = np.nan, np.inf, -np.inf, -0.0
    table[1030, 3], table[1031, 5] = np.inf, np.nan  # in the third block of rows, a row each
    path = tmp_path / "s.csv"
    write_series_csv(path, [f"c{i}" for i in range(7)], table)
    lines = path.read_text().splitlines()
    assert lines[0] == "c0,c1,c2,c3,c4,c5,c6" and len(lines) == 1301
    assert "inf" in lines[7] and "-inf" in lines[7] and lines[6].split(",")[2] == "nan"
    assert lines[1031].split(",")[3] == "inf" and lines[1032].split(",")[5] == "nan"
    back = np.loadtxt(path, delimiter=",", skiprows=1)
    assert np.array_equal(back, table, equal_nan=True) and np.signbit(back[9, 1])
    for shape in ((1, 4), (5, 1), (0, 3)):
        a = rng.standard_normal(shape)
        write_series_csv(path, [f"c{i}" for i in range(shape[1])], a)
        rows = path.read_text().splitlines()
        assert len(rows) == 1 + shape[0] and all(len(r.split(",")) == shape[1] for r in rows)
        if shape[0]:
            assert np.array_equal(np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2), a)
