"""Today's and a baseline revision's figures, measured in alternation on the same machine.

    python benchmarks/compare.py [--baseline REV] [--pairs N] [--runs 20] BENCH [BENCH ...]
    python benchmarks/compare.py core-flight fmu-flight fmu-setup          # the in-process figures
    python benchmarks/compare.py --pairs 3 campaign-fmu campaign-core      # small campaigns

Benchmarks (``all`` for every one):

- ``core-flight``: one 60 s hc-A flight in process (``tedhr_fmu.orchestrator.run.fly``, as a campaign with
  ``--backend core`` flies it), thread CPU and wall time;
- ``fmu-flight``: the same flight through the FMUs (the worker's FMU system kept, reset per flight);
- ``fmu-setup``: a campaign worker's per-flight set-up through the FMUs, measured as a flight of one
  control step (0.01 s): fmi2Reset, parameters and initialisation of the five FMUs, one step;
- ``campaign-fmu``, ``campaign-core``: a campaign of ``--runs`` flights each of hc-A and fc-B on an
  embedded LocalCluster of 2 workers, wall time including the cluster's start-up, and (in brackets)
  the mean wall time of one flight in a worker, as the store records it.

The baseline (default: 378302a, the commit issue 15 started from) is exported with ``git archive``
into a cache folder (``--cache``, reused; nothing is added to the repository) and run with this
interpreter and ``PYTHONPATH`` pointing at its ``src/`` and its root, once it is checked that its
packages then import from its tree (``--venv``: a venv of its own in that folder instead). Its FMUs
are built there on first use. The current tree runs as installed in this interpreter.

Each side is one long-lived process (imports, FMU instantiation and numba's caches paid once, in a
warm-up run); the two are asked for one measurement each in turn, N pairs, the side that goes first
alternating, so that the machine's drifting speed (5 engineers share 2 cores) falls on both alike.
Printed: every pair as it comes, then per side the median and range, and the median and range of the
per-pair ratios current / baseline. No target is asserted here: the figures are for reading.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_BASELINE = "378302a"
BENCHES = {
    "core-flight": "one 60 s hc-A flight in process",
    "fmu-flight": "one 60 s hc-A flight through the FMUs (system kept, reset per flight)",
    "fmu-setup": "per-flight set-up through the FMUs: a 0.01 s hc-A flight (reset, parameters, init, 1 step)",
    "campaign-fmu": "campaign of R flights each of hc-A and fc-B, --backend fmu, 2 workers, incl. start-up",
    "campaign-core": "campaign of R flights each of hc-A and fc-B, --backend core, 2 workers, incl. start-up",
}

# The head of a measuring process run in either tree (argv[1]): ``imp`` looks a package up under the
# project's namespace first, then at the top level (the layout before issue 15), and refuses a module
# that does not come from the tree under test rather than measure it (benchmarks/bench_bridge.py too).
TREE_IMPORT = r'''
import importlib, sys
from pathlib import Path
ROOT = Path(sys.argv[1]).resolve()

def _map_tree():
    # A tree whose tedhr_fmu/__init__.py adds the repository's folders to its __path__ (an importable
    # checkout) finds its sub-packages itself. Older trees: their own [tool.setuptools.package-dir]
    # (tedhr_fmu.orchestrator = "orchestrator", ...), so that the sub-packages come from their folders, not
    # from the installed tree's editable finder, in this process and in the processes it starts with CHILD
    import importlib.abc, importlib.util, tomllib
    init = ROOT / "src" / "tedhr_fmu" / "__init__.py"
    if init.is_file() and "__path__.append" in init.read_text():
        return
    try:
        dirs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    except (OSError, ValueError, KeyError):
        return
    mapped = {name: ROOT / folder for name, folder in dirs.items() if "." in name}

    class TreeFinder(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            folder = mapped.get(name)
            if folder is None or not (folder / "__init__.py").is_file():
                return None
            return importlib.util.spec_from_file_location(name, folder / "__init__.py",
                                                          submodule_search_locations=[str(folder)])
    if mapped:
        sys.meta_path.insert(0, TreeFinder())

_map_tree()

def imp(name):
    for full in ("tedhr_fmu." + name, name):
        try:
            mod = importlib.import_module(full)
        except ImportError:
            continue
        if ROOT in Path(mod.__file__).resolve().parents:
            return mod
    raise SystemExit(f"{Path(sys.argv[0]).name}: {name} does not import from {ROOT}")
'''

RUN_MODULE = TREE_IMPORT + r'''
import runpy
name = sys.argv[2]
sys.argv = [name] + sys.argv[3:]
runpy.run_module(name, run_name="__main__", alter_sys=True)
'''
"""``python -c RUN_MODULE TREE MODULE ARGS...``: ``python -m MODULE ARGS...`` with the tree's packages."""

# The measuring process, run in either tree: only APIs both have (flight, campaign).
_SERVER = TREE_IMPORT + r'''
import json, os, tempfile, time, warnings
warnings.simplefilter("ignore")
RUNS = int(sys.argv[2])

def main():
    # (package, module): "orchestrator" is tedhr_fmu.orchestrator today and a top-level package before
    run, scen, camp, cfg = (imp("orchestrator" + "." + m) for m in ("run", "scenarios", "campaign", "configs"))
    sc = run.apply_overrides(scen.load_scenario("A"), seed=1)
    one_step = run.apply_overrides(sc, duration=0.01)
    configs = [cfg.parse_config("hc-A"), cfg.parse_config("fc-B")]

    def campaign(backend, runs):
        import sqlite3
        with tempfile.TemporaryDirectory() as d:
            camp.run_campaign(configs, runs, 1, Path(d), workers=2, backend=backend, quiet=True)
            db = sqlite3.connect(Path(d) / "store.sqlite")
            flight = db.execute("SELECT avg(wall) FROM flights").fetchone()[0]
            db.close()
        return {"flight": flight}

    benches = {
        "core-flight": (lambda: run.fly("hc", sc, "core"), lambda: run.fly("hc", sc, "core")),
        "fmu-flight": (lambda: run.fly("hc", sc, "fmu"), lambda: run.fly("hc", sc, "fmu")),
        "fmu-setup": (lambda: run.fly("hc", one_step, "fmu"), lambda: run.fly("hc", one_step, "fmu")),
        "campaign-fmu": (lambda: campaign("fmu", 1), lambda: campaign("fmu", RUNS)),
        "campaign-core": (lambda: campaign("core", 1), lambda: campaign("core", RUNS)),
    }
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        cmd, name = line.split()
        warm, fn = benches[name]
        if cmd == "warm":
            warm()
            print(json.dumps({"warm": name}), flush=True)
            continue
        w0, c0 = time.perf_counter(), time.thread_time()
        more = fn()
        out = {"wall": time.perf_counter() - w0, "cpu": time.thread_time() - c0}
        if isinstance(more, dict):
            out.update(more)
        print(json.dumps(out), flush=True)

if __name__ == "__main__":
    main()
'''


class CompareError(RuntimeError):
    pass


def git(*args: str, binary: bool = False):
    r = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=not binary)
    if r.returncode != 0:
        err = r.stderr if not binary else r.stderr.decode(errors="replace")
        raise CompareError(f"git {' '.join(args)}: {err.strip()}")
    return r.stdout


def baseline_tree(rev: str, cache: Path) -> tuple[Path, str]:
    """The baseline's files in ``cache/<sha>`` (exported once with git archive, then reused)."""
    sha = git("rev-parse", "--verify", f"{rev}^{{commit}}").strip()
    tree = cache / sha[:12]
    if not (tree / ".compare-complete").exists():
        shutil.rmtree(tree, ignore_errors=True)
        tree.mkdir(parents=True)
        with tarfile.open(fileobj=io.BytesIO(git("archive", "--format=tar", sha, binary=True))) as tar:
            tar.extractall(tree, filter="data")
        (tree / ".compare-complete").write_text(sha + "\n")
    return tree, sha


_WHERE = ("import importlib, json, sys\nout = {}\nfor n in ('tedhr_fmu', 'orchestrator', 'fmus'):\n"
          "    try:\n        out[n] = importlib.import_module(n).__file__\n"
          "    except ImportError:\n        out[n] = None\nprint(json.dumps(out))")


def imports_from(python: str, env: dict, tree: Path) -> bool:
    """Whether the baseline's packages import from its own tree with this interpreter and environment."""
    r = subprocess.run([python, "-c", _WHERE], capture_output=True, text=True, env=env, cwd=tree)
    if r.returncode != 0:
        return False
    files = json.loads(r.stdout)
    return all(f is not None and tree.resolve() in Path(f).resolve().parents for f in files.values())


def baseline_python(tree: Path, own_venv: bool) -> tuple[str, dict, str]:
    """(interpreter, environment, how) that run the baseline from its tree."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tree / "src"), str(tree)]))
    if not own_venv and imports_from(sys.executable, env, tree):
        return sys.executable, env, "this interpreter, PYTHONPATH = its src/ and root"
    venv = tree / ".venv"
    python = str(venv / "bin" / "python")
    if not Path(python).exists():
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        subprocess.run([python, "-m", "pip", "install", "-q", "-e", str(tree)], check=True)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if not imports_from(python, env, tree):
        raise CompareError(f"the baseline in {tree} does not import from its tree, not even from its own venv")
    return python, env, f"its own venv ({venv})"


class Side:
    """One long-lived measuring process in one tree."""

    def __init__(self, label: str, python: str, env: dict, tree: Path, runs: float, log: Path,
                 script: str = _SERVER) -> None:
        """``script``: the measuring process's source (argv: tree, ``runs``); it answers each line of
        stdin with one JSON line (benchmarks/bench_bridge.py brings its own)."""
        self.label, self.log = label, log
        self.err = open(log, "w")
        self.proc = subprocess.Popen([python, "-c", script, str(tree), str(runs)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=self.err, text=True, env=env, cwd=tree)
        self.ready = self._read()  # the script's first line

    def _read(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            self.proc.wait()
            self.err.flush()
            tail = self.log.read_text()[-3000:]
            raise CompareError(f"the {self.label} process ended (exit {self.proc.returncode}); its log "
                               f"({self.log}) ends with:\n{tail}")
        return json.loads(line)

    def ask(self, cmd: str, name: str) -> dict:
        self.proc.stdin.write(f"{cmd} {name}\n")
        self.proc.stdin.flush()
        return self._read()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.err.close()


def spread(xs: list[float], scale: float, unit: str) -> str:
    return (f"median {statistics.median(xs) * scale:8.1f} {unit}, range {min(xs) * scale:.1f}-"
            f"{max(xs) * scale:.1f} {unit}")


def compare(name: str, sides: tuple[Side, Side], pairs: int) -> None:
    base, cur = sides
    campaign = name.startswith("campaign")
    key, scale, unit = ("wall", 1.0, "s") if campaign else ("cpu", 1e3, "ms")
    print(f"\n{name}: {BENCHES[name]}; "
          f"{'wall time' if campaign else 'thread CPU (wall in brackets)'}", flush=True)
    for side in sides:
        side.ask("warm", name)
    got: dict[str, list[dict]] = {base.label: [], cur.label: []}
    for k in range(pairs):
        order = sides if k % 2 == 0 else sides[::-1]
        for side in order:
            got[side.label].append(side.ask("time", name))
        b, c = got[base.label][-1], got[cur.label][-1]
        extra = (f" [a flight in a worker {b['flight']:.3f} / {c['flight']:.3f} s]" if campaign
                 else f" [{b['wall'] * scale:.1f} / {c['wall'] * scale:.1f}]")
        print(f"  pair {k + 1:2d} ({order[0].label} first): baseline {b[key] * scale:8.1f} {unit}, current "
              f"{c[key] * scale:8.1f} {unit}{extra}, current/baseline {c[key] / b[key]:.2f}", flush=True)
    bs, cs = [m[key] for m in got[base.label]], [m[key] for m in got[cur.label]]
    ratios = sorted(c / b for b, c in zip(bs, cs))
    print(f"  baseline: {spread(bs, scale, unit)}")
    print(f"  current:  {spread(cs, scale, unit)}")
    print(f"  current/baseline per pair: median {statistics.median(ratios):.2f}, range "
          f"{ratios[0]:.2f}-{ratios[-1]:.2f}", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bench", nargs="+", help=f"benchmarks: {', '.join(BENCHES)} or all")
    ap.add_argument("--baseline", default=DEFAULT_BASELINE, help=f"git revision (default {DEFAULT_BASELINE})")
    ap.add_argument("--pairs", type=int, default=None, help="measurement pairs (default 9 for flights, 3 for campaigns)")
    ap.add_argument("--runs", type=int, default=20, help="flights per configuration of the campaign benchmarks")
    ap.add_argument("--cache", default=None, help="folder for the baseline's tree (default: a folder of the "
                                                   "user's cache, reused between calls)")
    ap.add_argument("--venv", action="store_true", help="run the baseline in a venv of its own")
    args = ap.parse_args(argv)
    names = list(BENCHES) if args.bench == ["all"] else args.bench
    bad = [n for n in names if n not in BENCHES]
    if bad:
        ap.error(f"unknown benchmark {', '.join(bad)}; choose among {', '.join(BENCHES)} or all")
    if args.pairs is not None and args.pairs < 1:
        ap.error(f"--pairs {args.pairs}: need at least one pair")
    if args.runs < 1:
        ap.error(f"--runs {args.runs}: need at least one flight per configuration")
    cache = Path(args.cache) if args.cache else (
        Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "tedhr-fmu-compare")
    try:
        tree, sha = baseline_tree(args.baseline, cache)
        python, env, how = baseline_python(tree, args.venv)
        print(f"baseline {args.baseline} = {sha[:12]} in {tree} ({how})")
        print(f"current  {git('rev-parse', '--short', 'HEAD').strip()}"
              f"{' + uncommitted changes' if git('status', '--porcelain', '--untracked-files=no').strip() else ''}"
              f" in {ROOT} ({sys.executable})", flush=True)
        logs = Path(tempfile.mkdtemp(prefix="tedhr-compare-"))
        base = Side("baseline", python, env, tree, args.runs, logs / "baseline.log")
        try:
            cur = Side("current", sys.executable, {k: v for k, v in os.environ.items() if k != "PYTHONPATH"},
                       ROOT, args.runs, logs / "current.log")
            try:
                for name in names:
                    pairs = args.pairs or (3 if name.startswith("campaign") else 9)
                    compare(name, (base, cur), pairs)
            finally:
                cur.close()
        finally:
            base.close()
    except CompareError as exc:
        print(f"compare: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
