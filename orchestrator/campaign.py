"""``tedhr campaign``: Monte-Carlo flights on Dask, resumable, reproducible.

Each flight's seeds come from (campaign seed, configuration name, flight index) through
numpy's SeedSequence, so the table depends neither on the number of workers nor on the
order in which flights finish. The embedded cluster is a dask.distributed LocalCluster
with one single-threaded worker process per core (``--workers``); ``--scheduler ADDRESS``
uses an existing cluster instead. Results go to ``store.sqlite`` (see :mod:`.store`) as they
finish; the table (``table.md``, ``table.csv``) and box plots (``boxplots.png``) are made
from the store at the end, so a resumed campaign gives the same table as an
uninterrupted one.
"""

from __future__ import annotations

import argparse
import json
import sqlite3
import sys
import threading
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tedhr_fmu import __version__
from tedhr_fmu.kpis import CAUSES
from tedhr_fmu.params import VehicleParams
from tedhr_fmu.profiles import Profile, ProfileError, load_profile
from tedhr_fmu.scenarios import Scenario

from .cluster import ClusterError, Scheduler, add_scheduler_arguments, client as dask_client, interrupted, scheduler_option, store_failed
from .configs import PAPER_CONFIGS, PAPER_TABLE, Config, parse_config
from .host.progress import Progress
from .results import atomic_write, sweep_temporaries, write_json
from .options import add_aerodynamics_argument, add_profile_argument, apply_overrides
from .run import BACKENDS, _scenario_dict, feasibility_warnings
from .worker import fly_chunk, fly_one  # noqa: F401 - the tasks, re-exported
from .scenarios import ScenarioError, load_scenario
from .store import KPI_NAMES, Store, StoreError


class CampaignError(RuntimeError):
    pass


def flight_seed(campaign_seed: int, config: str, index: int) -> int:
    """Deterministic seed of one flight, in [0, 2^30) so that its derived noise and turbulence seeds
    (2 s, 2 s + 1) fit an FMI Integer."""
    ss = np.random.SeedSequence([campaign_seed, zlib.crc32(config.encode()), index])
    return int(ss.generate_state(1, np.uint32)[0] >> np.uint32(2))


@dataclass(frozen=True)
class Flights:
    """The flights of one configuration: stored under ``name``, flight i seeded with
    ``flight_seed(campaign seed, seed_name, i)``, ``controller`` on ``scenario``; ``model`` is the vehicle
    the controller is built for when it differs from the plant's. A campaign's seed_name is its name; a
    sweep's cells share their controller-scenario's (common random numbers: cells differ only in the
    swept values, and the cell of the campaign's values is the campaign's)."""

    name: str
    controller: str
    scenario: Scenario
    seed_name: str
    model: VehicleParams | None = None


def check_counts(runs: int, workers: int | None) -> None:
    if runs < 1:
        raise CampaignError(f"--runs {runs}: a campaign needs at least one flight per configuration")
    if workers is not None and workers < 1:
        raise CampaignError(f"--workers {workers}: need at least one worker")


CHUNK_MAX = 8
"""Most flights of one configuration in one Dask task (see :func:`chunk_size`)."""


def chunk_size(flights: int, workers: int) -> int:
    """Flights per task for ``flights`` to fly on ``workers`` workers.

    A task pays the scheduler's round trip and the shipping of its scenario once; its flights share the
    worker's set-up of the configuration (the FMU system, looked up once). Up to :data:`CHUNK_MAX` = 8
    flights (about 2 s of a worker's time through the FMUs) amortise that; no more than a quarter of
    each worker's share, so that two workers still get several tasks each to balance (a worker idles at
    most one chunk at the end), and a small campaign or sweep keeps one flight per task."""
    return max(1, min(CHUNK_MAX, flights // (4 * max(1, workers))))


def chunks(todo: list[tuple["Flights", int]], size: int) -> list[tuple["Flights", list[int]]]:
    """``todo`` ((configuration, flight index) pairs, in order) cut into runs of at most ``size`` flights of
    one configuration each."""
    out: list[tuple[Flights, list[int]]] = []
    for g, i in todo:
        if out and out[-1][0] is g and len(out[-1][1]) < size:
            out[-1][1].append(i)
        else:
            out.append((g, [i]))
    return out


def summarise(rows: list[dict]) -> dict:
    ok = [r for r in rows if not r["diverged"]]
    out: dict = {"runs": len(rows), "diverged": len(rows) - len(ok)}
    for k in KPI_NAMES:
        vals = np.array([r[k] for r in ok], dtype=float)
        # the spread of the values shifted by the first (the same spread, computed without the mean's
        # rounding): n equal values have a spread of exactly 0, not the mean's rounding error
        out[k] = {"mean": float(vals.mean()) if len(vals) else None,
                  "std": float((vals - vals[0]).std(ddof=1)) if len(vals) > 1 else (0.0 if len(vals) else None)}
    times = [r["diverged_at"] for r in rows if r["diverged"]]
    if times:
        out["diverged_at"] = {"mean": float(np.mean(times)), "min": float(np.min(times)), "max": float(np.max(times))}
        out["diverged_cause"] = cause_counts(rows)
    return out


def cause_counts(rows: list[dict]) -> dict[str, int]:
    """How many of the flights diverged by each cause (docs/design.md §8), in the order of kpis.CAUSES."""
    found = [r.get("diverged_cause") or "unknown" for r in rows if r["diverged"]]
    return {c: found.count(c) for c in (*CAUSES, "unknown") if c in found}


def causes_text(counts: dict[str, int]) -> str:
    """``attitude 2, ground 1``."""
    return ", ".join(f"{c} {n}" for c, n in counts.items())


def table_markdown(table: dict) -> str:
    names = list(table)
    lines = ["| KPI | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    units = {"e_p": "m", "e_a": "deg", "u_n": "Hz^2", "u_e": "Hz"}
    for k in KPI_NAMES:
        cells = []
        for n in names:
            m = table[n][k]
            cells.append("--" if m["mean"] is None else f"{m['mean']:.4g} ± {m['std']:.2g}")
        lines.append(f"| {k} [{units[k]}] | " + " | ".join(cells) + " |")
        paper = []
        for n in names:
            p = PAPER_TABLE.get(n, "n/a")
            paper.append("n/a" if p == "n/a" else ("--" if p is None else f"{p[k]:.4g}"))
        lines.append(f"| {k} paper | " + " | ".join(paper) + " |")
    lines.append("| runs | " + " | ".join(str(table[n]["runs"]) for n in names) + " |")
    lines.append("| diverged | " + " | ".join(
        f"{table[n]['diverged']}" + (f" (at {table[n]['diverged_at']['mean']:.1f} s; "
                                     f"{causes_text(table[n]['diverged_cause'])})" if table[n]["diverged"] else "")
        for n in names) + " |")
    return "\n".join(lines) + "\n"


def table_csv(table: dict) -> str:
    rows = ["configuration,runs,diverged,diverged_at_mean,diverged_cause,"
            + ",".join(f"{k}_mean,{k}_std,{k}_paper" for k in KPI_NAMES)]
    for n, t in table.items():
        p = PAPER_TABLE.get(n)
        cells = [n, str(t["runs"]), str(t["diverged"]), str(t.get("diverged_at", {}).get("mean", "")),
                 " ".join(f"{c}:{k}" for c, k in t.get("diverged_cause", {}).items())]
        for k in KPI_NAMES:
            cells += ["" if t[k]["mean"] is None else repr(t[k]["mean"]),
                      "" if t[k]["std"] is None else repr(t[k]["std"]), "" if not p else repr(p[k])]
        rows.append(",".join(cells))
    return "\n".join(rows) + "\n"


def boxplots(store: Store, names: list[str], runs: int, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 4, figsize=(16, 4))
    units = {"e_p": "m", "e_a": "deg", "u_n": "Hz^2", "u_e": "Hz"}
    for ax, k in zip(axes, KPI_NAMES):
        data = [[r[k] for r in store.rows(n, runs) if not r["diverged"]] or [np.nan] for n in names]
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(names) + 1), names, rotation=30)
        ax.set_title(f"{k} [{units[k]}]")
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=100), mode="wb")
    plt.close(fig)


def run_campaign(configs: list[Config], runs: int, seed: int, out: Path, workers: int | None = None,
                 scheduler: Scheduler = None, backend: str = "core", overrides: dict | None = None,
                 fmu_dir: str | None = None, quiet: bool = False, profile: Profile | None = None,
                 chunk: int | None = None) -> dict:
    """Fly what the store in ``out`` lacks of ``runs`` flights per configuration, then write the table;
    ``chunk``: flights per Dask task (default :func:`chunk_size`; the results do not depend on it)."""
    check_counts(runs, workers)
    if chunk is not None and chunk < 1:
        raise CampaignError(f"chunk {chunk}: a task needs at least one flight")
    overrides = overrides or {}
    profile = profile or load_profile()
    scenarios = {c.name: apply_overrides(load_scenario(c.scenario, profile), **overrides) for c in configs}
    if not quiet:
        for line in feasibility_warnings({Path(c.scenario).stem: scenarios[c.name] for c in configs}):
            print(f"tedhr campaign: warning: {line}", file=sys.stderr)
    store = Store(Path(out) / "store.sqlite")
    sweep_temporaries(Path(out))  # half-written tables of a killed campaign
    try:
        fly_missing(store, [Flights(c.name, c.controller, scenarios[c.name], c.name) for c in configs], runs, seed,
                    backend, profile, fmu_dir, workers, scheduler, quiet, chunk=chunk)
        table = {c.name: summarise(store.rows(c.name, runs)) for c in configs}
        out = Path(out)
        atomic_write(out / "table.md", lambda f: f.write(table_markdown(table)))
        atomic_write(out / "table.csv", lambda f: f.write(table_csv(table)))
        write_json(out / "table.json", table)
        boxplots(store, [c.name for c in configs], runs, out / "boxplots.png")
        return table
    finally:
        store.close()
        closed()


def fly_missing(store: Store, groups: list[Flights], runs: int, seed: int, backend: str, profile: Profile,
                fmu_dir: str | None, workers: int | None, scheduler: Scheduler, quiet: bool,
                label: str = "campaign", chunk: int | None = None) -> None:
    """Register every configuration (refused if the store holds it with other settings), then fly
    the flights among the first ``runs`` of each that the store does not hold yet, in tasks of
    ``chunk`` flights of one configuration (default :func:`chunk_size`), each flight committed to
    the store as it arrives."""
    for g in groups:
        fingerprint = {"controller": g.controller, "backend": backend, "version": __version__,
                       "campaign_seed": seed, "scenario": _scenario_dict(g.scenario), "profile": profile.to_dict()}
        if g.seed_name != g.name:
            fingerprint["seed_name"] = g.seed_name
        if g.model is not None:
            fingerprint["controller_model"] = g.model.to_dict()
        store.register(g.name, fingerprint)
    todo = [(g, i) for g in groups for i in sorted(set(range(runs)) - store.done(g.name))]
    if todo:
        _execute(store, todo, seed, backend, fmu_dir, workers, scheduler, quiet, label, chunk)


def _execute(store, todo, seed, backend, fmu_dir, workers, scheduler, quiet, label, chunk=None) -> None:
    import queue
    import uuid
    from .worker_plugin import FreeFmusAtClose, WarmStart
    client, cluster = dask_client(workers, scheduler)
    client.register_plugin(FreeFmusAtClose())
    # each controller's kernels (and FMU system) loaded by every worker before its first flight
    first = {}
    for g, _ in todo:
        first.setdefault(g.controller, (g.controller, g.scenario))
    client.register_plugin(WarmStart(backend, list(first.values()), fmu_dir, own_workers=cluster is not None))
    bar = Progress(label, quiet=quiet, delay=0.0, total=len(todo))
    left = {}  # flights still to come per configuration: a line when one is complete
    for g, _ in todo:
        left[g.name] = left.get(g.name, 0) + 1
    n_workers = len(client.scheduler_info().get("workers", {})) or workers or 1
    size = chunk or chunk_size(len(todo), n_workers)
    # Results arrive on one queue, from two sources: each flight as its worker sends it (an event of the
    # topic), and each chunk's whole result when its task ends (the authority: an event may come later
    # than the task's end, or twice when a chunk is retried after a worker died). A flight is committed
    # the first time it arrives.
    arrivals: queue.Queue = queue.Queue()
    topic = f"tedhr-flights-{uuid.uuid4().hex}"
    client.subscribe_topic(topic, lambda event: arrivals.put(("flight", json.loads(event[1]))))
    pending = {(g.name, i) for g, i in todo}
    n_done = 0

    def commit(name: str, i: int, s: int, kpis: dict, wall: float) -> None:
        nonlocal n_done
        if (name, i) not in pending:
            return
        pending.discard((name, i))
        store.add(name, i, s, kpis, wall)
        n_done += 1
        rate = n_done / max(bar.elapsed(), 1e-9)
        bar.count(n_done, f"{60 * rate:.1f} flights/min, eta {(len(todo) - n_done) / rate:.0f} s")
        left[name] -= 1
        if left[name] == 0:
            bar.line(f"{name}: complete, {len(store.done(name))} flights stored "
                     f"({n_done}/{len(todo)} flights of this run after {bar.elapsed():.0f} s)")

    try:
        futures = []
        for g, idx in chunks(todo, size):
            flights = [(i, flight_seed(seed, g.seed_name, i)) for i in idx]
            f = client.submit(fly_chunk, g.name, g.controller, g.scenario, flights, backend, fmu_dir, g.model,
                              topic, key=f"flights-{g.name}-{idx[0]}-{len(idx)}-{flights[0][1]}", pure=False)
            f.add_done_callback(lambda f, g=g: arrivals.put(("chunk", (g.name, f))))
            futures.append(f)
        chunks_left = len(futures)
        while chunks_left:
            kind, x = arrivals.get()
            if kind == "flight":
                commit(*x)
                continue
            name, f = x
            chunks_left -= 1
            for i, s, kpis, wall in f.result():  # raises the task's error, if any
                commit(name, i, s, kpis, wall)
        bar.done(f"{label}: {n_done} flights in {bar.elapsed():.1f} s")
    except BaseException:
        _close(client, cluster, topic)
        raise
    # every flight is stored: the embedded cluster's shutdown (some 0.3 s of waiting for its workers)
    # runs beside the writing of the table and plots; the command waits for it before it returns
    closing = threading.Thread(target=_close, args=(client, cluster, topic), name="tedhr-cluster-close")
    closing.start()
    _CLOSING.append(closing)


_CLOSING: list = []
"""Clusters of finished runs being shut down (:func:`closed` waits for them)."""


def _close(client, cluster, topic: str) -> None:
    try:
        client.unsubscribe_topic(topic)
        if cluster is None:  # the user's cluster: a worker that joins later has no warm start for a campaign that is over
            from .worker_plugin import WarmStart
            client.unregister_worker_plugin(WarmStart.name)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def closed() -> None:
    """Wait until the clusters of the runs that finished are shut down."""
    while _CLOSING:
        _CLOSING.pop().join()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=int, default=500, help="flights per configuration (default 500)")
    p.add_argument("--configs", default=",".join(PAPER_CONFIGS),
                   help=f"comma-separated <controller>-<scenario> (default {','.join(PAPER_CONFIGS)})")
    add_profile_argument(p)
    p.add_argument("--seed", type=int, default=1, help="campaign seed (default 1)")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: every core)")
    add_scheduler_arguments(p)
    p.add_argument("--out", default="campaign", help="campaign folder (default ./campaign); rerun to resume")
    p.add_argument("--backend", default="fmu", choices=BACKENDS,
                   help="'fmu': each worker loads the FMUs once and resets them between flights (default); "
                        "'core': the same loop in process, bit-identical results, about 1.2x faster")
    p.add_argument("--fmu-dir", default=None, help="folder of built FMUs for --backend fmu")
    p.add_argument("--duration", type=float, default=None, help="flight duration [s] (default: the scenario's)")
    add_aerodynamics_argument(p)
    p.add_argument("--json", action="store_true", help="print the final table as one JSON object")
    p.add_argument("--quiet", action="store_true")


def main(args: argparse.Namespace) -> int:
    try:
        configs = [parse_config(c.strip()) for c in args.configs.split(",") if c.strip()]
        if not configs:
            raise CampaignError("--configs is empty")
        if len({c.name for c in configs}) != len(configs):
            raise CampaignError("--configs names a configuration twice")
        table = run_campaign(configs, args.runs, args.seed, Path(args.out), args.workers, scheduler_option(args),
                             args.backend, {"duration": args.duration, "aerodynamics": args.aerodynamics}, args.fmu_dir, args.quiet or args.json,
                             load_profile(args.profile))
    except KeyboardInterrupt:
        return interrupted("campaign", Path(args.out))
    except (CampaignError, ClusterError, StoreError, ScenarioError, ProfileError, ValueError) as exc:
        print(f"tedhr campaign: error: {exc}", file=sys.stderr)
        return 2
    except sqlite3.DatabaseError as exc:  # the store could not be written, or is damaged
        return store_failed("campaign", Path(args.out), exc)
    except OSError as exc:  # a table or plot that cannot be written
        print(f"tedhr campaign: error: cannot write to {args.out}: {exc.strerror or exc} "
              f"({exc.filename or args.out}); choose a writable --out folder", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(table))
    elif not args.quiet:
        print(table_markdown(table))
        print(f"results in {args.out}/ (table.md, table.csv, boxplots.png, store.sqlite)")
    return 0


__all__ = ["run_campaign", "flight_seed", "summarise", "cause_counts", "causes_text", "main", "add_arguments", "Flights", "fly_missing",
           "check_counts", "chunk_size", "chunks", "fly_chunk"]
