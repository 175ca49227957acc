"""The divergence rule (docs/design.md §8, issue 22 item 3): position, ground impact and a sustained
attitude error, each with its cause and time, the same in both drivers and through the FMUs, stored
and shown by campaigns and sweeps.

The flights' times are checked against their recorded series: the first sample at which the rule's
condition holds, computed here from the series alone (numpy, not the KPI kernel)."""

from __future__ import annotations

import dataclasses
import math
import sqlite3

import numpy as np
import pytest

from tedhr_fmu import kpis
from tedhr_fmu.orchestrator.campaign import run_campaign, summarise, table_csv, table_markdown
from tedhr_fmu.orchestrator.configs import parse_config
from tedhr_fmu.orchestrator.results import kpi_table
from tedhr_fmu.orchestrator.run import apply_overrides, fly
from tedhr_fmu.orchestrator.scenarios import load_scenario
from tedhr_fmu.orchestrator.store import Store, StoreError
from tedhr_fmu.orchestrator.sweep import _summary, atlas_csv, cell_stats
from tedhr_fmu.params import KpiParams, ParameterError

Q0 = np.array([1.0, 0.0, 0.0, 0.0])
Q_ROLL = np.array([math.cos(1.2), math.sin(1.2), 0.0, 0.0])  # 137.5 deg about x
U = np.full(6, 1600.0)
OFF = dict(diverge_attitude_deg=180.0, ground_height=-1000.0)  # the position rule alone


def scenario(delay: float, seed: int = 1, **kpi):
    sc = apply_overrides(load_scenario("A"), seed=seed, delay=delay)
    return dataclasses.replace(sc, kpi=sc.kpi.replace(**kpi)) if kpi else sc


def conditions(s: dict, kpi: KpiParams) -> dict[str, np.ndarray]:
    """Per recorded sample, whether each cause's condition holds, from the series alone."""
    t, p, p_r = s["t"], s["p"], s["p_r"]
    e_a = np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(s["q"] * s["q_r"], axis=1)), 0.0, 1.0)))
    z, z_r, h = p[:, 2], p_r[:, 2], kpi.ground_height
    flown = np.concatenate([[False], np.maximum.accumulate(z > h)[:-1]])  # above h at an earlier sample
    above = e_a > kpi.diverge_attitude_deg
    sustained = np.zeros(len(t), dtype=bool)
    start = None
    for k in range(len(t)):
        start = (k if start is None else start) if above[k] else None
        sustained[k] = start is not None and t[k] - t[start] >= kpi.diverge_attitude_time - 1e-12
    return {"position": np.linalg.norm(p - p_r, axis=1) > kpi.diverge_distance,
            "ground": flown & (z <= h) & (z_r > h), "attitude": sustained}


def first_divergence(s: dict, kpi: KpiParams) -> tuple[float | None, str | None]:
    """(time, cause) of the first sample at which a condition holds (causes in the rule's order)."""
    c = conditions(s, kpi)
    hit = c["position"] | c["ground"] | c["attitude"]
    if not hit.any():
        return None, None
    k = int(np.argmax(hit))
    return float(s["t"][k]), next(n for n in ("position", "ground", "attitude") if c[n][k])


def both_drivers(controller: str, sc):
    """The flight as one compiled call and on the timeline's Python driver (a progress callback): equal
    bit for bit, KPIs and series."""
    a = fly(controller, sc, "core")
    seconds = []
    b = fly(controller, sc, "core", seconds.append)
    assert seconds and a.kpis == b.kpis
    assert np.array_equal(a.table().view(np.uint64), b.table().view(np.uint64))
    assert fly(controller, sc, "core", record=False).kpis == a.kpis
    return a


# --- flights


@pytest.mark.parametrize("kpi, cause", [({}, "ground"), ({"ground_height": -1000.0}, "attitude"),
                                        ({"diverge_attitude_deg": 180.0}, "ground")])
def test_a_tumbling_flight_diverges_by_ground_or_attitude(kpi, cause):
    """HC in A at a 40 ms delay flips over within a second and falls onto the ground near the reference
    (it stays within 5 m: the position rule alone calls it not diverged, e_a 95.7 deg over 60 s). Seed 1
    lands at 1.13 s before it has been 0.5 s beyond 90 deg; then, tilted on the ground, it is beyond 90
    deg or not as the reference steps: the attitude rule alone sees it later (30.5 s here)."""
    sc = scenario(0.04, **kpi)
    r = both_drivers("hc", sc)
    k = r.kpis
    assert k.diverged and k.diverged_cause == cause
    at, why = first_divergence(r.series, sc.kpi)
    assert (k.diverged_at, k.diverged_cause) == (at, why)
    assert r.series["t"][-1] == k.diverged_at and k.samples == len(r.series["t"]) - 1  # stopped there
    assert np.linalg.norm(r.series["p"] - r.series["p_r"], axis=1).max() < 5.0
    d = k.to_dict()
    assert d["diverged_cause"] == cause and d["diverged_at"] == k.diverged_at


def test_the_position_rule_alone_misses_the_tumble():
    r = both_drivers("hc", scenario(0.04, **OFF))
    assert not r.kpis.diverged and r.kpis.e_a > 90.0 and r.kpis.samples == 6000


def test_a_flight_that_leaves_the_reference_diverges_by_position():
    """FC in A at a 30 ms delay: oscillations that grow until it is 5 m from the reference."""
    sc = scenario(0.03)
    r = both_drivers("fc", sc)
    assert r.kpis.diverged and r.kpis.diverged_cause == "position"
    assert (r.kpis.diverged_at, "position") == first_divergence(r.series, sc.kpi)
    assert np.linalg.norm(r.series["p"][-1] - r.series["p_r"][-1]) > 5.0


def test_a_normal_flight_does_not_diverge():
    """hc-A at the paper's 12 ms: the 90 deg yaw step at 10 s gives e_a about 90 deg for one sample, far
    from the rule's 0.5 s; the vehicle never comes back down to 5 cm after take-off."""
    sc = scenario(0.012)
    r = both_drivers("hc", sc)
    assert not r.kpis.diverged and r.kpis.diverged_cause is None and r.kpis.samples == 6000
    assert first_divergence(r.series, sc.kpi) == (None, None)
    assert "diverged_cause" not in r.kpis.to_dict() and "diverged_at" not in r.kpis.to_dict()


def test_the_fmus_judge_as_the_core():
    """Through the six FMUs (compiled and on the driver): the same cause and time as in process."""
    sc = apply_overrides(load_scenario("A"), seed=1, delay=0.04, duration=3.0)
    core = fly("hc", sc, "core")
    seconds = []
    for r in (fly("hc", sc, "fmu"), fly("hc", sc, "fmu", seconds.append)):
        assert r.kpis == core.kpis and r.kpis.diverged_cause == "ground"


# --- the rule on hand-made series


def series(n, z=1.0, z_r=1.0, q=Q0):
    """n samples 10 ms apart: p = (0, 0, z), p_r = (0, 0, z_r), attitude q against the identity."""
    col = lambda x: np.broadcast_to(np.asarray(x, dtype=float), (n,)).copy()
    zs, zrs = col(z), col(z_r)
    p = np.column_stack([np.zeros(n), np.zeros(n), zs])
    p_r = np.column_stack([np.zeros(n), np.zeros(n), zrs])
    qs = np.tile(q, (n, 1)) if np.ndim(q) == 1 else q
    return np.arange(n) * 0.01, p, p_r, qs, np.tile(Q0, (n, 1)), np.tile(U, (n, 1)), np.tile(U, (n, 1))


def test_attitude_must_stay_beyond_the_bound_for_the_whole_time():
    n = 200
    t, p, p_r, q, q_r, u, ua = series(n)
    q[20:69] = Q_ROLL     # 49 samples: 0.48 s beyond the bound, then back
    q[100:] = Q_ROLL      # from 1.00 s on: diverged at 1.50 s, the samples before it counted
    r = kpis.kpis_from_series(t, p, p_r, q, q_r, u, ua)
    assert r.diverged_cause == "attitude" and r.diverged_at == pytest.approx(1.5) and r.samples == 150
    assert r.e_a == pytest.approx((49 + 50) * 137.50987083139756 / 150)
    r = kpis.kpis_from_series(t, p, p_r, q, q_r, u, ua, divergence=KpiParams(diverge_attitude_time=0.48))
    assert r.diverged_cause == "attitude" and r.diverged_at == pytest.approx(0.68)
    r = kpis.kpis_from_series(t, p, p_r, q, q_r, u, ua, divergence=KpiParams(diverge_attitude_time=0.0))
    assert r.diverged_at == pytest.approx(0.2) and r.samples == 20  # one sample beyond is enough
    assert not kpis.kpis_from_series(t, p, p_r, q, q_r, u, ua, divergence=KpiParams(diverge_attitude_deg=140.0)).diverged


def test_ground_counts_after_take_off_and_below_a_flying_reference():
    z = np.concatenate([np.zeros(30), np.linspace(0.0, 1.0, 50), np.linspace(1.0, 0.0, 40), np.zeros(30)])
    r = kpis.kpis_from_series(*series(len(z), z=z))
    k = int(np.argmax((np.arange(len(z)) > 40) & (z <= 0.05)))
    assert r.diverged_cause == "ground" and r.diverged_at == pytest.approx(k * 0.01) and r.samples == k
    # on the ground before take-off, or below 5 cm only once the reference is down there too: not diverged
    assert not kpis.kpis_from_series(*series(100, z=0.0)).diverged
    assert not kpis.kpis_from_series(*series(len(z), z=z, z_r=z)).diverged
    # a hop at take-off below the ground height does not arm the rule
    hop = np.zeros(50)
    hop[1] = 0.001
    assert not kpis.kpis_from_series(*series(50, z=hop)).diverged


def test_causes_at_one_sample_in_order_and_non_finite():
    """At 0.05 s the vehicle is 6 m off, back on the ground and 0.05 s beyond the attitude bound: the
    causes are tried as position, ground, attitude; a non-finite value earlier wins."""
    t, p, p_r, q, q_r, u, ua = series(60, z=np.r_[np.ones(5), np.zeros(55)], q=Q_ROLL)
    p[5:, 0] = 6.0
    rule = dict(diverge_attitude_time=0.05)
    got = lambda **kw: (lambda r: (r.diverged_cause, r.diverged_at, r.samples))(
        kpis.kpis_from_series(t, p, p_r, q, q_r, u, ua, divergence=KpiParams(**rule, **kw)))
    assert got() == ("position", pytest.approx(0.05), 5)
    p[5:, 0] = 0.0
    assert got() == ("ground", pytest.approx(0.05), 5)
    assert got(ground_height=-1000.0) == ("attitude", pytest.approx(0.05), 5)
    p[3, 1] = math.nan
    assert got() == ("nonfinite", pytest.approx(0.03), 3)


def test_the_rule_parameters_are_bounded():
    d = KpiParams()
    assert (d.diverge_distance, d.diverge_attitude_deg, d.diverge_attitude_time, d.ground_height) == (5.0, 90.0, 0.5, 0.05)
    for bad in ({"diverge_attitude_deg": 0.0}, {"diverge_attitude_deg": 181.0}, {"diverge_attitude_time": -0.1},
                {"ground_height": -2000.0}, {"ground_height": 101.0}):
        with pytest.raises(ParameterError, match=next(iter(bad))):
            KpiParams(**bad)
    assert list(kpis.divergence_rule(2.0)) == [2.0, 90.0, 0.5, 0.05]  # a number: the distance, defaults else


# --- stored and shown


def test_campaign_stores_and_shows_the_cause(tmp_path):
    table = run_campaign([parse_config("hc-A")], 2, 1, tmp_path, workers=1, backend="core", quiet=True,
                         overrides={"delay": 0.04, "duration": 3.0})
    t = table["hc-A"]
    assert t["diverged"] == 2 and t["diverged_cause"] == {"ground": 2}
    with sqlite3.connect(tmp_path / "store.sqlite") as db:
        stored = db.execute("SELECT diverged, diverged_at, diverged_cause FROM flights ORDER BY idx").fetchall()
    assert [(d, c) for d, _, c in stored] == [(1, "ground"), (1, "ground")] and all(0 < a < 3 for _, a, _ in stored)
    md = (tmp_path / "table.md").read_text()
    assert "| diverged | 2 (at " in md and "ground 2)" in md
    assert "diverged_cause" in (tmp_path / "table.csv").read_text().splitlines()[0]
    assert "ground:2" in (tmp_path / "table.csv").read_text()


def test_tables_show_the_causes():
    rows = [{"e_p": 0.1, "e_a": 1.0, "u_n": 4000.0, "u_e": 0.0, "diverged": 1, "diverged_at": 1.0,
             "diverged_cause": "ground", "samples": 100},
            {"e_p": 0.1, "e_a": 1.0, "u_n": 4000.0, "u_e": 0.0, "diverged": 1, "diverged_at": 3.0,
             "diverged_cause": "attitude", "samples": 300},
            {"e_p": 0.1, "e_a": 1.0, "u_n": 4000.0, "u_e": 0.0, "diverged": 0, "diverged_at": None,
             "diverged_cause": None, "samples": 6000}]
    s = summarise(rows)
    assert s["diverged_cause"] == {"attitude": 1, "ground": 1}
    assert "2 (at 2.0 s; attitude 1, ground 1)" in table_markdown({"hc-A": s})
    assert "attitude:1 ground:1" in table_csv({"hc-A": s})
    st = cell_stats(rows)
    atlas = {"axes": [{"key": "timing.delay"}],
             "cells": [{"cell": {"timing.delay": 0.04}, "feasibility_margin_min": 1.1, "controllers": {"hc": st}}]}
    assert "| 0.04 | hc | 2/3 (attitude 1, ground 1) |" in _summary(atlas)
    head, row = atlas_csv(atlas).splitlines()[:2]
    assert head.split(",")[8] == "diverged_cause" and row.split(",")[8] == "attitude:1 ground:1"
    text = kpi_table({"hc-A": {"diverged": True, "diverged_at": 1.13, "diverged_cause": "ground"}})
    assert "at 1.13 s (ground)" in text


def test_a_store_without_causes_is_refused(tmp_path):
    path = tmp_path / "store.sqlite"
    with sqlite3.connect(path) as db:  # the flights table as written before causes were stored
        db.executescript("""
            CREATE TABLE configs (name TEXT PRIMARY KEY, fingerprint TEXT NOT NULL);
            CREATE TABLE flights (
                config TEXT NOT NULL, idx INTEGER NOT NULL, seed INTEGER NOT NULL,
                e_p REAL, e_a REAL, u_n REAL, u_e REAL,
                diverged INTEGER NOT NULL, diverged_at REAL, samples INTEGER NOT NULL,
                wall REAL NOT NULL, PRIMARY KEY (config, idx));
            INSERT INTO flights VALUES ('hc-A', 0, 1, 2.4, 95.7, 11443.0, 42.6, 0, NULL, 6000, 0.4);
        """)
    with pytest.raises(StoreError, match="no diverged_cause column.*position rule alone.*1 flights.*new --out"):
        Store(path)
    with sqlite3.connect(path) as db:  # left as it was
        assert [r[1] for r in db.execute("PRAGMA table_info(flights)")][-3] == "diverged_at"
    s = Store(tmp_path / "new.sqlite")
    s.add("hc-A", 0, 1, {"e_p": 0.1, "e_a": 1.0, "u_n": 1.0, "u_e": 0.0, "diverged": True, "diverged_at": 1.13,
                         "diverged_cause": "ground", "samples": 113}, 0.1)
    assert s.rows("hc-A")[0]["diverged_cause"] == "ground"
    s.close()
