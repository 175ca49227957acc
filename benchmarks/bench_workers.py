"""A campaign's embedded Dask workers from cold: start-up, first and later flights, memory, imports.

    python benchmarks/bench_workers.py [--backend fmu|core] [--runs 3] [--baseline REV]

Each run is a fresh process that does what ``tedhr campaign`` does before and while it flies: the
embedded cluster (orchestrator/cluster.py: 2 workers on TLS), then one task per worker and
configuration (hc-A, fc-B), each a chunk of two 60 s flights (campaign.fly_chunk). Printed per run:

- ``cluster``: wall time from the start (imports included) to a client with its workers connected;
- ``warm``: what the tree does next before the first task (today: the workers' warm start,
  orchestrator/worker_plugin.py; nothing in trees without it);
- ``first``/``second``: the wall time of a fresh worker's first flight and of the flight after it,
  as fly_chunk measures them (the first pays the imports and numba's cache loads unless the worker
  was warmed at its start);
- ``ready``: wall time from the call to the first flight's result (what the user waits before the
  campaign flies at its steady rate: ``cluster`` plus the first flight);
- ``rss``: each worker's resident memory after its flights [MB] (also its proportional and private
  memory, from /proc/self/smaps_rollup: the pages of shared libraries, which every worker maps from
  the same files, count once across the processes there), the part of it that is pages of files read
  and never written (shared libraries' code and constants, LLVM's among them), and the heavy packages
  it imported.

With ``--baseline REV`` the same runs alternate with the revision REV's tree (exported and run as
benchmarks/compare.py does), the side that goes first alternating, and both are printed with ranges.
Nothing is asserted: the figures are for reading.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare import ROOT, TREE_IMPORT, baseline_python, baseline_tree  # noqa: E402

HEAVY = ("scipy", "matplotlib", "numba", "distributed", "control", "fmpy", "lxml", "pythonfmu")

CHILD = TREE_IMPORT + r'''
import json, time, warnings
warnings.simplefilter("ignore")
backend = sys.argv[2]
HEAVY = %r

def worker_facts():
    import os, sys
    rss = 0
    with open("/proc/self/statm") as f:
        rss = int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    kb = {}
    try:  # proportional and private memory: the shared libraries' pages count once across the processes
        with open("/proc/self/smaps_rollup") as f:
            for line in f:
                parts = line.split()
                if len(parts) == 3 and parts[2] == "kB":
                    kb[parts[0].rstrip(":")] = int(parts[1])
    except OSError:
        pass
    uss = kb.get("Private_Clean", 0) + kb.get("Private_Dirty", 0)
    # of the resident pages, those of files read and never written (the shared libraries' code and
    # constants: the page cache's, shared by every process that maps the file), and LLVM's among them
    clean = llvm = 0
    try:
        path = None
        with open("/proc/self/smaps") as f:
            for line in f:
                parts = line.split()
                if parts and "-" in parts[0] and not parts[0].endswith(":"):
                    path = parts[5] if len(parts) > 5 and parts[5].startswith("/") else None
                elif path and parts[0] in ("Shared_Clean:", "Private_Clean:"):
                    clean += int(parts[1])
                    llvm += int(parts[1]) if path.endswith("libllvmlite.so") else 0
    except OSError:
        pass
    return {"rss": rss / 2**20, "pss": kb.get("Pss", 0) / 1024, "uss": uss / 1024, "clean": clean / 1024,
            "llvm": llvm / 1024, "heavy": sorted(m for m in HEAVY if m in sys.modules)}

t0 = time.perf_counter()
cluster_mod, camp, cfg, run, scen = (imp("orchestrator." + m) for m in ("cluster", "campaign", "configs", "run",
                                                                          "scenarios"))
configs = [cfg.parse_config("hc-A"), cfg.parse_config("fc-B")]
scenarios = [run.apply_overrides(scen.load_scenario(c.scenario)) for c in configs]
try:  # what a campaign does before its first task, where the tree has it (issue 26)
    wk, plugins = imp("orchestrator.worker"), imp("orchestrator.worker_plugin")
except SystemExit:
    wk = plugins = None
client, cluster = cluster_mod.client(2, None)
client.wait_for_workers(2)
t_cluster = time.perf_counter() - t0
if plugins is not None:
    import inspect
    own = {"own_workers": True} if "own_workers" in inspect.signature(plugins.WarmStart).parameters else {}
    client.register_plugin(plugins.WarmStart(backend, [(c.controller, sc) for c, sc in zip(configs, scenarios)],
                                             **own))  # as tedhr campaign registers it on its embedded cluster
workers = list(client.scheduler_info()["workers"])
t_warm = time.perf_counter() - t0 - t_cluster
futures = []
for w, c, sc in zip(workers, configs, scenarios):
    futures.append(client.submit(camp.fly_chunk, c.name, c.controller, sc, [(0, 11), (1, 12)], backend, None,
                                 workers=[w], pure=False))
first_done = None
walls = []
for f in futures:
    out = f.result()
    first_done = first_done or time.perf_counter() - t0
    walls.append([w for *_, w in out])
facts = list(client.run(worker_facts).values())
client.close()
cluster.close()
print(json.dumps({"cluster": t_cluster, "warm": t_warm, "ready": first_done, "first": max(w[0] for w in walls),
                  "second": max(w[1] for w in walls), "rss": [f["rss"] for f in facts],
                  "pss": [f.get("pss", 0) for f in facts], "uss": [f.get("uss", 0) for f in facts],
                  "clean": [f.get("clean", 0) for f in facts], "llvm": [f.get("llvm", 0) for f in facts],
                  "heavy": facts[0]["heavy"]}))
''' % (HEAVY,)


def one(python: str, env: dict | None, tree: Path, backend: str) -> dict:
    r = subprocess.run([python, "-c", CHILD, str(tree), backend], capture_output=True, text=True, env=env,
                       cwd=tree, timeout=600)
    if r.returncode != 0:
        raise SystemExit(f"bench_workers child for {tree} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def summary(name: str, rows: list[dict]) -> None:
    def rng(key, scale=1.0, unit="s"):
        v = [r[key] * scale for r in rows]
        return f"{statistics.median(v):.2f} {unit} ({min(v):.2f}-{max(v):.2f})"
    def mem(key):
        v = [x for r in rows for x in r.get(key, [])]
        return f"{statistics.median(v):.0f} MB ({min(v):.0f}-{max(v):.0f})" if v else "-"
    print(f"  {name}: cluster {rng('cluster')}, ready {rng('ready')}, first flight {rng('first')}, "
          f"second {rng('second')}; worker memory: resident {mem('rss')}, proportional {mem('pss')}, "
          f"private {mem('uss')}; of the resident, files' pages never written {mem('clean')}, LLVM's among them "
          f"{mem('llvm')}; imports {', '.join(rows[-1]['heavy'])}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--backend", default="fmu", choices=("fmu", "core"))
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--baseline", default=None, help="a git revision to alternate with")
    ap.add_argument("--cache", default=str(Path.home() / ".cache" / "tedhr-bench"))
    args = ap.parse_args()
    sides = [("current", sys.executable, None, ROOT)]
    if args.baseline:
        tree, sha = baseline_tree(args.baseline, Path(args.cache))
        python, env, _ = baseline_python(tree, False)
        sides.append((f"baseline {sha[:9]}", python, env, tree))
    rows: dict[str, list[dict]] = {name: [] for name, *_ in sides}
    for i in range(args.runs):
        order = sides if i % 2 == 0 else sides[::-1]
        for name, python, env, tree in order:
            r = one(python, env, tree, args.backend)
            rows[name].append(r)
            print(f"run {i + 1} {name}: cluster {r['cluster']:.2f} s, warm {r.get('warm', 0.0):.2f} s, ready {r['ready']:.2f} s, first flight "
                  f"{r['first']:.3f} s, second {r['second']:.3f} s, rss {', '.join(f'{x:.0f}' for x in r['rss'])} MB",
                  flush=True)
    print(f"backend {args.backend}, 2 workers, {args.runs} cold runs per side:")
    for name in rows:
        summary(name, rows[name])


if __name__ == "__main__":
    main()
