"""The `tedhr` command line: default run, --json, options, and every error case."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent / "tedhr"


def tedhr(*args, timeout=300):
    return subprocess.run([str(BIN), *args], capture_output=True, text=True, timeout=timeout)


def test_version_and_help():
    r = tedhr("--version")
    assert r.returncode == 0 and "tedhr-fmu 0." in r.stdout
    r = tedhr("--help")
    assert r.returncode == 0 and all(c in r.stdout for c in ("run", "campaign", "build-fmus"))


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "results"
    r = tedhr("run", "--out", str(out))
    return r, out


def test_default_run_prints_table_and_writes_results(default_run):
    r, out = default_run
    assert r.returncode == 0, r.stderr
    for name in ("fc-ideal", "fc-A", "hc-A"):
        assert name in r.stdout
        header = (out / f"{name}.csv").read_text().splitlines()[0]
        assert header.startswith("t [s],p[1] [m]") and "u[6] [Hz2]" in header
    assert "(paper)" in r.stdout and "0.042" in r.stdout
    kpis = json.loads((out / "kpis.json").read_text())
    assert list(kpis) == ["fc-ideal", "fc-A", "hc-A"]
    assert all(not k["diverged"] and 0 < k["e_p"] < 0.05 for k in kpis.values())
    for png in ("pose.png", "mismatch.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*.tmp"))  # no temporary files left


def test_json_output(tmp_path):
    r = tedhr("run", "--scenario", "C", "--controller", "hcplus", "--duration", "5", "--no-plots",
              "--json", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert list(data) == ["hcplus-C"]
    assert set(data["hcplus-C"]) >= {"e_p", "e_a", "u_n", "u_e", "diverged"}
    assert r.stderr == ""  # --json implies no progress bar


def test_divergence_reported_with_time(tmp_path):
    """A 30 kg vehicle: 294 N of weight against 164 N of thrust at full spin, it cannot lift off."""
    toml = tmp_path / "strict.toml"
    toml.write_text('[kpi]\ndiverge_distance = 0.5\n[vehicle]\nmass = 30.0\n')
    r = tedhr("run", "--scenario", str(toml), "--controller", "hc", "--json", "--no-plots",
              "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    k = json.loads(r.stdout)["hc-strict"]
    assert k["diverged"] is True and 0.0 < k["diverged_at"] < 5.0


def test_options_delay_seed_no_noise(tmp_path):
    base = ["run", "--controller", "hc", "--scenario", "A", "--duration", "3", "--no-plots", "--json", "--quiet"]
    a = json.loads(tedhr(*base, "--seed", "1", "--out", str(tmp_path / "a")).stdout)
    b = json.loads(tedhr(*base, "--seed", "2", "--out", str(tmp_path / "b")).stdout)
    c = json.loads(tedhr(*base, "--seed", "1", "--no-noise", "--delay", "0", "--out", str(tmp_path / "c")).stdout)
    a2 = json.loads(tedhr(*base, "--seed", "1", "--out", str(tmp_path / "a2")).stdout)
    assert a == a2 and a != b and a != c


@pytest.mark.parametrize("args,message", [
    (["--scenario", "nosuch"], "unknown scenario 'nosuch'"),
    (["--config", "pid-A"], "bad configuration 'pid-A'"),
    (["--delay", "-0.1"], "delay = -0.1"),
])
def test_bad_arguments(tmp_path, args, message):
    r = tedhr("run", *args, "--out", str(tmp_path / "x"))
    assert r.returncode != 0
    assert message in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()


def test_bad_toml_and_bad_parameter(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[wind\nw20 = 3\n")
    r = tedhr("run", "--scenario", str(bad), "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "bad TOML" in r.stderr and "Traceback" not in r.stderr
    neg = tmp_path / "neg.toml"
    neg.write_text("[vehicle]\nmass = -1.0\n")
    r = tedhr("run", "--scenario", str(neg), "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "mass = -1.0" in r.stderr
    unk = tmp_path / "unk.toml"
    unk.write_text("[wind]\nspeed = 3\n")
    r = tedhr("run", "--scenario", str(unk), "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "speed" in r.stderr


def test_missing_and_broken_fmus_keep_earlier_results(tmp_path, default_run):
    _, good = default_run
    out = tmp_path / "out"
    shutil.copytree(good, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    empty = tmp_path / "empty"
    empty.mkdir()
    r = tedhr("run", "--fmu-dir", str(empty), "--out", str(out))
    assert r.returncode == 2 and "missing" in r.stderr and "tedhr build-fmus" in r.stderr
    broken = tmp_path / "broken"
    shutil.copytree(Path(__file__).resolve().parents[1] / "fmus" / "build", broken)
    (broken / "TedhrPlant.fmu").write_bytes(b"not a zip file")
    r = tedhr("run", "--fmu-dir", str(broken), "--out", str(out))
    assert r.returncode == 2 and "TedhrPlant.fmu" in r.stderr and "Traceback" not in r.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


CORE = ["--backend", "core", "--duration", "1", "--no-plots", "--quiet"]


def test_reused_out_holds_only_the_last_run(tmp_path):
    """Before: a reused --out kept the CSVs of the earlier run's other configurations."""
    from tedhr_fmu.orchestrator.cli import main
    out = tmp_path / "o"
    assert main(["run", "--config", "fc-A", *CORE, "--out", str(out)]) == 0
    assert main(["run", "--config", "hc-hover", *CORE, "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["hc-hover.csv", "kpis.json", "run.json"]
    assert list(json.loads((out / "kpis.json").read_text())) == ["hc-hover"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]  # no staging folder left


def test_config_with_a_path_writes_only_inside_out(tmp_path):
    """Before: --config hc-/some/dir/s.toml wrote /some/dir/s.toml.csv, outside --out."""
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "s.toml").write_text('[reference]\nattitude = "level"\nradius = 0.0\n')
    from tedhr_fmu.orchestrator.cli import main
    out = tmp_path / "o"
    assert main(["run", "--config", f"hc-{elsewhere / 's.toml'}", *CORE, "--out", str(out)]) == 0
    assert sorted(p.name for p in elsewhere.iterdir()) == ["s.toml"]
    csvs = list(out.glob("*.csv"))
    assert len(csvs) == 1 and csvs[0].parent == out
    run = json.loads((out / "run.json").read_text())
    assert run["files"] == {f"hc-{elsewhere / 's.toml'}": csvs[0].stem}


def test_run_json_records_the_whole_scenario(tmp_path):
    """Before: run.json had no [vehicle] (nor anything not listed by hand)."""
    toml = tmp_path / "heavy.toml"
    toml.write_text("[vehicle]\nmass = 3.7\n[timing]\nmax_step = 0.0025\n")
    from tedhr_fmu.orchestrator.cli import main
    out = tmp_path / "o"
    assert main(["run", "--scenario", str(toml), "--controller", "hc", *CORE, "--out", str(out)]) == 0
    sc = json.loads((out / "run.json").read_text())["scenarios"]["hc-heavy"]
    assert sc["vehicle"]["mass"] == 3.7 and sc["timing"]["max_step"] == 0.0025
    from tedhr_fmu.scenarios import Scenario
    assert Scenario.from_dict(sc).vehicle.mass == 3.7  # the record is a loadable scenario


@pytest.mark.parametrize("text, words", [
    ('[timing]\nduration = "1"\n', ["duration = '1'", "a string"]),
    ('[reference]\nradius = "2"\n', ["radius = '2'", "a string"]),
    ("[sensors]\nenabled = \"false\"\n", ["enabled = 'false'", "true or false"]),
    ("[vehicle]\nmass = true\n", ["mass = True", "a boolean"]),
    ("[timing]\nduration = 1e6\n", ["duration = 1000000.0", "recorded in memory"]),
    ("[timing]\nmax_step = 1e-9\n", ["max_step = 1e-09", "RK4"]),
])
def test_bad_scenario_values_are_messages(tmp_path, capsys, text, words):
    """Before: TypeError tracebacks, or "false" flown as True and true as 1 kg (in process: fast)."""
    from tedhr_fmu.orchestrator.cli import main
    toml = tmp_path / "bad.toml"
    toml.write_text(text)
    assert main(["run", "--scenario", str(toml), "--controller", "hc", *CORE, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tedhr run: error: scenario file") and "Traceback" not in err
    for w in words:
        assert w in err, err
    assert not (tmp_path / "x").exists()


def test_out_that_is_not_a_results_folder(tmp_path, capsys):
    from tedhr_fmu.orchestrator.cli import main
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["run", "--config", "hc-hover", *CORE, "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert "is a file" in err and "Traceback" not in err
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    assert main(["run", "--config", "hc-hover", *CORE, "--out", str(tmp_path / "mine")]) == 2
    assert "folder of other files" in capsys.readouterr().err
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep"


def test_flight_without_a_step_is_refused_not_nan(tmp_path, capsys):
    """Before: --duration 0.004 (no 100 Hz step) wrote NaN KPIs into kpis.json (not even JSON)."""
    from tedhr_fmu.orchestrator.cli import main
    assert main(["run", "--config", "hc-hover", "--backend", "core", "--duration", "0.004", "--no-plots",
                 "--quiet", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "duration = 0.004" in err and "at least one step" in err
    assert not (tmp_path / "x").exists()
