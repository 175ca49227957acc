"""A campaign that runs out of disk (issue 24): the store cannot grow, SQLite rolls the write back and the
file stays valid, so the command says so (not "damaged, choose a new folder"), and the rerun resumes to
the table an uninterrupted campaign writes, byte for byte. The full disk is a file-size limit
(RLIMIT_FSIZE, as `ulimit -f 40`) on the real command; real Dask worker."""

from __future__ import annotations

import resource
import subprocess
import sys
from pathlib import Path

BIN = Path(sys.executable).parent / "tedhr"


def _campaign(out: Path, limit: int | None = None) -> subprocess.CompletedProcess:
    args = [str(BIN), "campaign", "--runs", "40", "--configs", "hc-A", "--backend", "core", "--duration", "1",
            "--workers", "1", "--out", str(out), "--quiet"]
    pre = (lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))) if limit else None
    return subprocess.run(args, capture_output=True, text=True, timeout=600, preexec_fn=pre)


def test_a_full_disk_leaves_an_intact_store_that_resumes_to_the_same_table(tmp_path):
    full, clean = tmp_path / "full", tmp_path / "clean"
    r = _campaign(full, limit=40 * 1024)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert "the store is intact with" in r.stderr and "rerun the same command to resume" in r.stderr, r.stderr
    assert "damaged" not in r.stderr
    assert _campaign(full).returncode == 0 and _campaign(clean).returncode == 0
    assert (full / "table.csv").read_bytes() == (clean / "table.csv").read_bytes()
