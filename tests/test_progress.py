"""Progress output: redrawn bars on a real terminal (a pty), whole lines in logs and pipes, for
runs and campaigns alike (one helper)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from tedhr_fmu.orchestrator.campaign import run_campaign
from tedhr_fmu.orchestrator.configs import parse_config
from tedhr_fmu.orchestrator.host.progress import Progress

BIN = Path(sys.executable).parent / "tedhr"


def _feed(bar: Progress) -> None:
    for k in range(31):  # few updates: a pty buffers only a few kB until the test reads it
        bar(k / 30)
    bar.done()


def test_log_file_gets_one_line_and_no_carriage_returns(tmp_path):
    """Before: a carriage-return update per simulated second went into a log that is not a terminal."""
    log = tmp_path / "log.txt"
    with open(log, "w") as f:
        assert not Progress("fc-A", stream=f).live  # a flight need not report to it (it stays compiled)
        _feed(Progress("fc-A", delay=0.0, stream=f))
    text = log.read_text()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 1 and lines[0].startswith("fc-A: done in ")


def test_terminal_gets_a_redrawn_bar(tmp_path):
    master, slave = os.openpty()  # a real terminal device
    try:
        with os.fdopen(slave, "w", closefd=True) as tty:
            assert tty.isatty()
            assert Progress("fc-A", stream=tty).live and not Progress("fc-A", quiet=True, stream=tty).live
            _feed(Progress("fc-A", delay=0.0, stream=tty))
        out = b""
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:
                break
            if not chunk:
                break
            out += chunk
    finally:
        os.close(master)
    text = out.decode()
    assert text.count("\r") >= 30 and "100.0 %" in text and text.endswith("\n")


def test_run_prints_a_line_per_configuration_into_a_pipe(tmp_path):
    r = subprocess.run([str(BIN), "run", "--config", "fc-A", "--config", "hc-hover", "--backend", "core",
                        "--duration", "2", "--no-plots", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "\r" not in r.stderr
    lines = r.stderr.splitlines()
    assert [ln.split(":")[0] for ln in lines] == ["fc-A", "hc-hover"]


def test_campaign_prints_a_line_per_configuration(tmp_path, capfd):
    """Real Dask workers; the campaign's own carriage-return counter went into logs before."""
    run_campaign([parse_config("fc-A"), parse_config("hc-hover")], 2, 1, tmp_path, workers=1,
                 overrides={"duration": 1.0}, quiet=False)
    err = capfd.readouterr().err
    assert "\r" not in err
    mine = [ln for ln in err.splitlines() if ln.startswith(("fc-A:", "hc-hover:", "campaign:"))]
    assert sorted(ln.split(":")[0] for ln in mine[:2]) == ["fc-A", "hc-hover"]
    assert all("complete, 2 flights stored" in ln for ln in mine[:2])
    assert mine[-1].startswith("campaign: 4 flights in ")
