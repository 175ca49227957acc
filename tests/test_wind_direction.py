"""FC-B's fate turns with the wind (docs/reproduction.md, findings 3 and 5): under the paper's drag law,
scenario B's wind along x_W supplies part of the lateral force the tilted set-points need and FC flies
it better than A; blowing towards 270 deg it opposes that force, FC saturates and leaves the reference,
and HC, which tilts its thrust into the wind, holds. One seed of the 6-seed study, through the
orchestrator's flight (core backend), checked against the divergence rule's own record."""

from __future__ import annotations

from dataclasses import replace

import pytest

from tedhr_fmu.orchestrator.run import fly
from tedhr_fmu.orchestrator.scenarios import load_scenario


def _b(direction_deg: float, seed: int = 1):
    sc = load_scenario("B").with_seed(seed)
    return replace(sc, wind=sc.wind.replace(direction_deg=direction_deg))


def test_fc_holds_b_with_the_wind_along_x_w_and_flies_it_better_than_a():
    b = fly("fc", _b(0.0), "core", record=False).kpis
    a = fly("fc", load_scenario("A").with_seed(1), "core", record=False).kpis
    assert not b.diverged and not a.diverged
    assert b.e_a < a.e_a and b.u_n < a.u_n  # the wind carries part of the set-points' lateral force


@pytest.mark.parametrize("controller, lost", [("fc", True), ("hc", False)])
def test_wind_towards_270_deg_loses_fc_not_hc(controller, lost):
    k = fly(controller, _b(270.0), "core", record=False).kpis
    assert k.diverged is lost
    if lost:
        assert k.diverged_cause == "position" and 10.0 < k.diverged_at < 60.0
    else:
        assert k.e_a < 5.0 and k.e_p < 0.2
