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
