"""No kernel calls BLAS, and the embedded cluster's workers never import scipy's linear algebra.

numba takes its BLAS from ``scipy.linalg.cython_blas``; the kernels' products are tedhr_fmu.small_linalg's
loops instead. A kernel that still called BLAS would, in a process where numba found no BLAS, fail to
compile, or, loaded from a cache compiled with BLAS, stop the process ("BLAS wrapper returned with an
error"): the flights below would not come back.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tedhr_fmu import _jit

pytestmark = pytest.mark.skipif(not _jit.ENABLED, reason="numba's BLAS only")

FLIGHTS = r"""
import json, sys
if sys.argv[1] == "blocked":
    sys.modules["scipy.linalg"] = None  # as if scipy had no linear algebra: numba finds no BLAS
from tedhr_fmu.orchestrator.run import apply_overrides, fly
from tedhr_fmu.orchestrator.scenarios import load_scenario
out = {}
for backend in ("core", "fmu"):
    for ctrl in ("fc", "hc", "hcplus"):
        for scen in ("A", "B"):
            r = fly(ctrl, apply_overrides(load_scenario(scen), duration=2.0, seed=3), backend, record=False)
            out[f"{backend}-{ctrl}-{scen}"] = r.kpis.to_dict()
print(json.dumps(out, default=float))
print("scipy.linalg loaded:", sys.modules.get("scipy.linalg") is not None)
"""


def _fly(mode: str) -> tuple[dict, str]:
    p = subprocess.run([sys.executable, "-c", FLIGHTS, mode], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    lines = p.stdout.strip().splitlines()
    return json.loads(lines[-2]), lines[-1]


def test_every_kernel_flies_without_blas():
    """FC, HC and HC+ in scenarios A and B, in process and through the FMUs, in a process where numba has
    no BLAS: the same KPIs, to the last bit, as in a process where it has."""
    blocked, said = _fly("blocked")
    normal, _ = _fly("normal")
    assert said == "scipy.linalg loaded: False"
    assert blocked == normal and len(blocked) == 12


def test_the_embedded_workers_leave_scipy_linalg_out():
    """The embedded cluster's workers (WarmStart with own_workers) fly without importing scipy.linalg, and
    give the KPIs of a worker of a user's cluster (own_workers False), which is left as numba makes it
    since other code may run there."""
    from tedhr_fmu.orchestrator.cluster import client as make_client
    from tedhr_fmu.orchestrator.configs import parse_config
    from tedhr_fmu.orchestrator.run import apply_overrides
    from tedhr_fmu.orchestrator.scenarios import load_scenario
    from tedhr_fmu.orchestrator.worker import fly_chunk
    from tedhr_fmu.orchestrator.worker_plugin import WarmStart
    c = parse_config("hc-A")
    sc = apply_overrides(load_scenario(c.scenario), duration=2.0)
    got = {}
    for own in (True, False):
        client, cluster = make_client(1, None)
        try:
            client.register_plugin(WarmStart("fmu", [(c.controller, sc)], None, own_workers=own))
            kpis = client.submit(fly_chunk, c.name, c.controller, sc, [(0, 11), (1, 12)], "fmu", None,
                                 pure=False).result()
            loaded = list(client.run(lambda: sys.modules.get("scipy.linalg") is not None).values())
        finally:
            client.close()
            cluster.close()
        got[own] = ([k for _, _, k, _ in kpis], loaded)
    assert got[True][1] == [False]  # (numba 0.68.1 imports it on a user's worker: not asserted, numba's own)
    assert got[True][0] == got[False][0]
