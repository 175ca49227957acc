"""Settings files a user (or another local user) hands to the suite (issue 24): the bridge's `--params`
is checked as PARAM_SET is, and every settings file (parameters, profiles, scenarios) is a regular file
of bounded size whose refusal names the real cause. Each case runs the real command line (the bridge
and `tedhr run` as subprocesses) and checks the exit status and the message, never a traceback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_bridge_helpers import free_port  # noqa: E402

from tedhr_fmu.mavlink_bridge.parameters import ParamStore  # noqa: E402
from tedhr_fmu.params import FCGains, HCGains, ParameterError  # noqa: E402
from tedhr_fmu.tomlfiles import MAX_FILE_BYTES  # noqa: E402

BIN = Path(sys.executable).parent / "tedhr"


def _bridge(params: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tedhr_fmu.mavlink_bridge", "--backend", "inprocess", "--params",
                           str(params), "--endpoint", f"udpout:127.0.0.1:{free_port()}", "--duration", "0.1"],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("text, says", [
    ('{"HC_K_PP": true}', "HC_K_PP = True is bool, not a number"),       # was: HC_K_PP became 1.0
    ('{"FC_R_F": "0.05"}', "FC_R_F = '0.05' is str, not a number"),      # was: accepted as 0.05
    ('{"FC_R_F": [0.05]}', "is list, not a number"),
    ('{"FC_R_F": 0.05,\n "HC_K_PP": }', "line 2 column 13"),             # the parse error names the line
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),                  # was: RecursionError traceback
])
def test_bridge_params_file_is_checked_as_param_set_is(tmp_path, text, says):
    path = tmp_path / "params.json"
    path.write_text(text)
    r = _bridge(path)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert str(path) in r.stderr and says in r.stderr, r.stderr


def test_bridge_params_file_refuses_a_device_behind_a_symlink(tmp_path):
    """A symlink to /dev/zero: refused at once, naming the device (was: MemoryError after reading it)."""
    link = tmp_path / "params.json"
    link.symlink_to("/dev/zero")
    r = _bridge(link)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "MemoryError" not in r.stderr
    assert "is a device (through the symlink to /dev/zero), not a regular file" in r.stderr, r.stderr


def test_params_file_size_limit_and_good_values(tmp_path):
    big = tmp_path / "big.json"
    big.write_text('{"FC_Q_P": 500.0}' + " " * MAX_FILE_BYTES)
    with pytest.raises(ParameterError, match="larger than 1048576 bytes"):
        ParamStore(big)
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"FC_Q_P": 500.0, "HC_K_PP": 40}))  # an integer is a number
    st = ParamStore(good)
    assert st.fc_gains() == FCGains(q_p=500.0) and st.hc_gains() == HCGains(k_pp=40.0)


@pytest.mark.parametrize("option", ["--profile", "--scenario"])
def test_profile_and_scenario_files_name_the_real_cause(tmp_path, option):
    """Before: a symlink to /dev/zero or a folder was 'no such file'."""
    link = tmp_path / "dev.toml"
    link.symlink_to("/dev/zero")
    folder = tmp_path / "folder.toml"
    folder.mkdir()
    what = option.lstrip("-")
    for path, says in ((link, "is a device (through the symlink to /dev/zero), not a regular file"),
                       (folder, "is a folder, not a regular file"),
                       (tmp_path / "missing.toml", "no such file")):
        r = subprocess.run([str(BIN), "run", option, str(path), "--backend", "core", "--duration", "0.1", "--no-plots",
                            "--quiet", "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
        assert says in r.stderr and what in r.stderr, (path, r.stderr)
