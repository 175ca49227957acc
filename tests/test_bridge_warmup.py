"""The bridge's start-up prepares every controller, so that a TEDHR_CTRL change in flight costs
the 100 Hz loop nothing.

Before: since python-control is imported lazily (only where FC's LQR gain is computed), the first
switch to FC imported it and computed the gain inside the loop: one step 1.6-3.2 s late on this
2-core machine (and tests/test_bridge.py::test_parameters, which waits 3 s for the answer,
failed when the machine was loaded). Now the start-up's warm-up builds the other controllers.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(__file__))
from test_bridge_helpers import free_port  # noqa: E402

from tedhr_fmu.mavlink_bridge.bridge import Bridge, BridgeConfig  # noqa: E402
from tedhr_fmu.controllers import fc  # noqa: E402


def _bridge() -> Bridge:
    return Bridge(BridgeConfig(controller="hc", endpoints=(f"udpout:127.0.0.1:{free_port()}",)))


def test_the_fc_gain_is_computed_before_real_time():
    """A bridge flying HC has FC's LQR gain for the stored parameters in the cache once it is up:
    switching to FC then computes nothing (failed before: a cache miss, the gain computed then)."""
    fc._lqr_gain.cache_clear()
    b = _bridge()
    try:
        before = fc._lqr_gain.cache_info()
        fc.lqr_gain(b.vehicle, b.params.fc_gains())
        after = fc._lqr_gain.cache_info()
        assert (after.hits, after.misses) == (before.hits + 1, before.misses)
    finally:
        b.close()


def test_the_bridge_needs_no_python_control(monkeypatch):
    """Without python-control a bridge starts and has FC's gain (scipy's LQR, controllers/fc.py)."""
    fc._lqr_gain.cache_clear()
    monkeypatch.setitem(sys.modules, "control", None)  # `import control` raises ImportError
    b = _bridge()
    try:
        assert b.controller.name == "hc" and fc._lqr_gain.cache_info().currsize == 1
    finally:
        b.close()
