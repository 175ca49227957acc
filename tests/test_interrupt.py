"""Ctrl-C during a sweep or a campaign (issue 24): one line that says what is kept and what to rerun,
exit status 130, no traceback from the command or from its Dask workers; the rerun completes.

Real commands in their own process group, real Dask workers, SIGINT sent to the whole group as a
terminal's Ctrl-C does, once the store holds some flights (polled, no fixed sleep)."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent / "tedhr"
COMMANDS = {
    "sweep": ["sweep", "--scenario", "A", "--controllers", "fc,hc", "--param", "timing.delay=0:0.02:5", "--runs", "40",
              "--backend", "core", "--workers", "2"],
    "campaign": ["campaign", "--runs", "200", "--configs", "fc-A,hc-A", "--backend", "core", "--duration", "20",
                 "--workers", "2"],
}


def _stored(out: Path) -> int:
    try:
        with sqlite3.connect(f"file:{out / 'store.sqlite'}?mode=ro", uri=True) as db:
            return db.execute("SELECT COUNT(*) FROM flights").fetchone()[0]
    except sqlite3.Error:
        return 0


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_ctrl_c_says_one_line_and_the_rerun_completes(command, tmp_path):
    out = tmp_path / "out"
    args = [str(BIN), *COMMANDS[command], "--out", str(out)]
    # a child of pytest: SIGINT at its default (a shell's background job would start with it ignored)
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 300
    while _stored(out) < 10 and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert p.poll() is None, "finished before it could be interrupted"
    os.killpg(p.pid, signal.SIGINT)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 130, err[-3000:]
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-3000:]
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"tedhr {command}: interrupted; the ") and "rerun the same command to resume" in last
    n = _stored(out)
    assert f"the {n} flights stored in {out} are kept" in last and n >= 10
    r = subprocess.run(args + ["--quiet"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert _stored(out) == (400 if command == "sweep" else 400)
