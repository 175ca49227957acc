"""The Dask cluster a campaign or a sweep flies on, and how its command ends when it cannot go on.

- :func:`client`: a client of ``--scheduler`` (with ``--scheduler-security`` credentials for a
  ``tls://`` one), or of an embedded LocalCluster on TLS with temporary credentials (docs/security.md);
- :func:`interrupted` and :func:`store_failed`: the one line a command prints at Ctrl-C, or when its
  store cannot be written, saying what is kept and what to do.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sqlite3
import sys
import threading
from pathlib import Path


class ClusterError(RuntimeError):
    """The cluster cannot be reached or set up; the message says why and what to do."""


Scheduler = str | tuple[str, str | None] | None
"""Where flights run: None (the embedded cluster), an address, or (address, security file)."""


def add_scheduler_arguments(p: argparse.ArgumentParser) -> None:
    """--scheduler and --scheduler-security (campaign and sweep)."""
    p.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler, e.g. tcp://host:8786 "
                   "or tls://host:8786 (default: an embedded cluster on TLS with temporary credentials)")
    p.add_argument("--scheduler-security", default=None, metavar="FILE",
                   help="TOML file with tls_ca_file, tls_client_cert, tls_client_key: the client credentials of a "
                        "tls:// --scheduler")


def scheduler_option(args: argparse.Namespace) -> tuple[str, str | None] | None:
    """What :func:`client` takes from the options: None (the embedded cluster) or (address, security file)."""
    if args.scheduler_security and not args.scheduler:
        raise ClusterError("--scheduler-security belongs to --scheduler (the embedded cluster makes its own)")
    return (args.scheduler, args.scheduler_security) if args.scheduler else None


SECURITY_KEYS = ("tls_ca_file", "tls_client_cert", "tls_client_key")
"""The keys of a ``--scheduler-security`` file: distributed's ``Security`` fields for a client."""


def scheduler_security(path: str | os.PathLike):
    """distributed's ``Security`` from a TOML file of :data:`SECURITY_KEYS` (paths; encryption required)."""
    from distributed.security import Security

    from tedhr_fmu.tomlfiles import read_table
    data = read_table(Path(path), "scheduler security", ClusterError)
    bad = sorted(set(data) - set(SECURITY_KEYS))
    if bad or not all(isinstance(data.get(k), str) for k in SECURITY_KEYS):
        raise ClusterError(f"scheduler security file {path}: give {', '.join(SECURITY_KEYS)} (paths to PEM files)"
                            + (f"; unknown keys {', '.join(bad)}" if bad else ""))
    for k in SECURITY_KEYS:
        if not Path(data[k]).is_file():
            raise ClusterError(f"scheduler security file {path}: {k} = {data[k]!r} is no file")
    return Security(**{k: data[k] for k in SECURITY_KEYS}, require_encryption=True)


def client(workers: int | None, scheduler: Scheduler):
    """A client of ``scheduler`` (an address, or (address, security file) from :func:`scheduler_option`),
    or of an embedded cluster when it is None.

    The embedded cluster speaks TLS with temporary credentials made for it (distributed's
    ``Security.temporary``: a CA and certificate in memory, never on disk): a process that does not hold
    them cannot connect to its scheduler or workers, so no other local user can run code in them."""
    import dask
    from dask.distributed import Client, LocalCluster
    from distributed.security import Security
    scheduler, security_file = scheduler if isinstance(scheduler, tuple) else (scheduler, None)
    if scheduler:
        security = scheduler_security(security_file) if security_file else None
        try:
            return Client(scheduler, timeout="10s", **({"security": security} if security else {})), None
        except (OSError, TimeoutError, TypeError) as exc:  # TypeError: a tls:// address without credentials
            raise ClusterError(f"cannot reach the Dask scheduler at {scheduler}: {exc}"
                                + ("; a tls:// scheduler needs --scheduler-security FILE" if isinstance(exc, TypeError)
                                   else "")) from None
    n = workers or os.cpu_count() or 1
    security = Security.temporary()
    # the workers start with SIGINT ignored (a disposition kept across exec): Ctrl-C reaches the whole
    # process group, and only this process should answer it (one line, interrupted(); the workers are
    # then shut down with the cluster) instead of every worker printing its own traceback
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main_thread else None
    try:
        # silence_logs: what the embedded cluster's workers log is the campaign's business: a task's error
        # reaches the client with its future and is reported there, a worker restarted retries its task,
        # and at a shutdown (Ctrl-C, or the end) a worker whose scheduler has just gone logs its failed
        # heartbeat as an ERROR with a traceback (seen in CI once in some ten interrupted sweeps)
        # no HTTP routes: distributed starts a plain-HTTP server beside every scheduler and worker whatever
        # dashboard_address says, and its default pages (the workers, their logs and call stacks, counts)
        # would be open to every local user of a cluster that takes only its own TLS clients
        with dask.config.set({"distributed.scheduler.http.routes": [], "distributed.worker.http.routes": []}):
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                   protocol="tls", security=security, silence_logs=logging.CRITICAL)
    finally:
        if main_thread:
            signal.signal(signal.SIGINT, previous)
    return Client(cluster, security=security), cluster


def _stored_flights(out: Path, check: bool = False) -> int | None:
    """The flights in the store of ``out``, read on a read-only connection; None when there is no readable
    store or (``check``) it fails SQLite's own quick_check."""
    try:
        with sqlite3.connect(f"file:{out / 'store.sqlite'}?mode=ro", uri=True) as db:
            if check and db.execute("PRAGMA quick_check").fetchone()[0] != "ok":
                return None
            return db.execute("SELECT COUNT(*) FROM flights").fetchone()[0]
    except sqlite3.Error:
        return None


def store_failed(command: str, out: Path, exc: sqlite3.DatabaseError) -> int:
    """The store refused a write: say whether it is damaged or only could not grow (a full disk, a
    file-size limit: SQLite rolls the transaction back and the file stays valid)."""
    n = _stored_flights(out, check=True)
    if n is not None:
        print(f"tedhr {command}: error: could not write to the store in {out} ({exc}: a full disk or a file-size "
              f"limit); the store is intact with {n} flight{'' if n == 1 else 's'}: free space, then rerun the same command to resume",
              file=sys.stderr)
    else:
        print(f"tedhr {command}: error: the store in {out} is damaged ({exc}); choose a new --out folder", file=sys.stderr)
    return 2


def interrupted(command: str, out: Path) -> int:
    """Ctrl-C: one line, what is kept and what to rerun; exit status 130 (128 + SIGINT)."""
    n = _stored_flights(out)
    kept = f"nothing was stored in {out} yet" if n is None else f"the {n} flights stored in {out} are kept"
    print(f"tedhr {command}: interrupted; {kept}: rerun the same command to resume", file=sys.stderr, flush=True)
    return 130


__all__ = ["ClusterError", "Scheduler", "add_scheduler_arguments", "scheduler_option", "scheduler_security", "client",
           "interrupted", "store_failed", "SECURITY_KEYS"]
