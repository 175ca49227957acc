"""The house's layers, from the package's whole import graph (function-level imports included).

Truth: every ``import`` and ``from ... import`` statement of every module of the package, read with
``ast`` (nothing is imported). The layers, bottom up:

- the core ``tedhr_fmu`` (physics and control): imports none of the layers above, nor FMI, MAVLink or
  Dask libraries;
- ``tedhr_fmu.fmus`` (the FMUs' slaves, their build and the SSP): the core only;
- ``tedhr_fmu.orchestrator.host`` (the FMI host layer, the HIL client and its MAVLink wire): the core and
  the FMUs' package, never the orchestrator above it nor the bridge;
- ``tedhr_fmu.orchestrator`` (CLI, campaigns, sweeps) and ``tedhr_fmu.mavlink_bridge``: the layers below;
  the bridge imports nothing of the orchestrator but its host layer, the orchestrator nothing of the bridge.

And no module imports itself back through others (no cycle).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from tedhr_fmu.fmus.stamp import named_imports

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"tedhr_fmu": ROOT / "src" / "tedhr_fmu", "tedhr_fmu.orchestrator": ROOT / "orchestrator",
           "tedhr_fmu.mavlink_bridge": ROOT / "mavlink_bridge", "tedhr_fmu.fmus": ROOT / "fmus"}
SUBPACKAGES = [p for p in FOLDERS if p != "tedhr_fmu"]
FOREIGN_TO_CORE = ("fmpy", "pythonfmu", "pymavlink", "mavsdk", "dask", "distributed", "libcosimpy")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg, folder in FOLDERS.items():
        for f in folder.rglob("*.py"):
            rel = f.relative_to(folder)
            if "build" in rel.parts or "examples" in rel.parts or (pkg == "tedhr_fmu" and rel.parts[0] in
                                                                    ("orchestrator", "mavlink_bridge", "fmus")):
                continue
            parts = [*rel.with_suffix("").parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([pkg, *parts])] = f
    return out


MODULES = _modules()


_imports = named_imports  # the reading the FMUs' resource lists use (fmus/stamp.py)


def _own(name: str) -> str | None:
    """The package module ``name`` refers to (itself or the module that defines the imported name)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


GRAPH = {m: {o for o in map(_own, _imports(m, f)) if o and o != m} for m, f in MODULES.items()}
EXTERNAL = {m: {i.split(".")[0] for i in _imports(m, f)} for m, f in MODULES.items()}


def layer(module: str) -> str:
    if module.startswith("tedhr_fmu.orchestrator.host"):
        return "host"
    for sub in SUBPACKAGES:
        if module == sub or module.startswith(sub + "."):
            return sub.rpartition(".")[2]
    return "core"


ALLOWED = {"core": {"core"}, "fmus": {"core", "fmus"}, "host": {"core", "fmus", "host"},
           "orchestrator": {"core", "fmus", "host", "orchestrator"},
           "mavlink_bridge": {"core", "fmus", "host", "mavlink_bridge"}}


def test_the_graph_is_read():
    """The reading sees what is there: a known import of each kind is in the graph."""
    assert "tedhr_fmu.orchestrator.host.system" in GRAPH["tedhr_fmu.orchestrator.host.cache"]  # relative
    assert "tedhr_fmu.orchestrator.host.builds" in GRAPH["tedhr_fmu.mavlink_bridge.fmu_backends"]  # absolute
    assert "tedhr_fmu.orchestrator.host.cache" in GRAPH["tedhr_fmu.orchestrator.run"]  # inside a function
    assert len(MODULES) > 80


def _cycles() -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(GRAPH[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    assert _cycles() == []


@pytest.mark.parametrize("module", sorted(MODULES))
def test_each_module_imports_only_its_layer_and_those_below(module):
    bad = sorted(o for o in GRAPH[module] if layer(o) not in ALLOWED[layer(module)])
    assert bad == [], f"{module} ({layer(module)}) imports {bad}"


def test_the_core_knows_nothing_of_fmi_mavlink_or_dask():
    bad = {m: sorted(EXTERNAL[m] & set(FOREIGN_TO_CORE)) for m in MODULES if layer(m) == "core"}
    assert {m: v for m, v in bad.items() if v} == {}


def test_one_direction_between_orchestrator_and_bridge():
    """The bridge uses the orchestrator's host layer only; the orchestrator (host included) never the bridge."""
    up = {o for m in MODULES if layer(m) == "mavlink_bridge" for o in GRAPH[m] if layer(o) in ("orchestrator",)}
    down = {o for m in MODULES if layer(m) in ("orchestrator", "host") for o in GRAPH[m]
            if layer(o) == "mavlink_bridge"}
    assert up == set() and down == set()
    assert any(layer(o) == "host" for m in MODULES if layer(m) == "mavlink_bridge" for o in GRAPH[m])


def test_no_module_over_450_lines():
    """Small modules: none of the package's modules is over 450 lines (the C FMI binary aside)."""
    long = {m: n for m, f in MODULES.items() if (n := len(f.read_text().splitlines())) > 450}
    assert long == {}
