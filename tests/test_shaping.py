"""The join-duration rule documented in tedhr_fmu.shaping: the bound estimates, then x1.3 at a
time (at most 12 times) until the sampled profile respects |x'| and |x''|."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tedhr_fmu.shaping import ShapingLimits, SmoothTarget

V, A, J = 2.0, 2.0, 10.0


def estimate(D: float, dV: float) -> float:
    """The docstring's T = max(t_min, 2.1875 D / v_max, sqrt(7.513 D / a_max), (52.5 D / j_max)^(1/3),
    1.875 dV / a_max), computed here from the formula, not from the module."""
    return max(0.5, 2.1875 * D / V, math.sqrt(7.513 * D / A), (52.5 * D / J) ** (1 / 3), 1.875 * dV / A)


@pytest.mark.parametrize("x1, v0", [(1.0, 0.0), (10.0, 0.0), (-1.0, 1.9), (0.0, 1.9), (5.0, -1.9)])
def test_join_duration_is_the_estimate_lengthened_by_1_3(x1, v0):
    s = SmoothTarget([0.0], ShapingLimits(v_max=(V,), a_max=(A,), j_max=(J,)))
    if v0:
        s.set_target(0.0, v=[v0])  # cruising at v0 when the position set-point arrives
    t = 20.0
    x, v, _, _ = s(t)
    T = s.set_target(t, x=[x1])
    k = math.log(T / estimate(abs(x1 - x[0]), abs(v[0]))) / math.log(1.3)
    assert abs(k - round(k)) < 1e-3 and 0 <= round(k) <= 12, k  # a whole number of x1.3 steps
    if v0:
        assert round(k) >= 1  # reversing from cruise needs lengthening: the rule is exercised
    # the result respects the bounds (2 % tolerance, and the start's own speed), densely sampled
    ts = np.linspace(t, t + T, 2001)
    prof = np.array([[c[0] for c in s(ti)[1:3]] for ti in ts])
    assert np.max(np.abs(prof[:, 0])) <= max(V, abs(v0)) * 1.02 + 1e-9
    assert np.max(np.abs(prof[:, 1])) <= A * 1.02 * 1.05  # 33 samples bound it; between them a little more
    if round(k) >= 1:  # and the previous, shorter duration would not have: lengthening was needed
        T_prev = T / 1.3
        s2 = SmoothTarget([0.0], ShapingLimits(v_max=(V,), a_max=(A,), j_max=(J,)))
        if v0:
            s2.set_target(0.0, v=[v0])
        start = np.array(s2(t))
        end = s2._end_state(start, np.array([[x1], [np.nan], [np.nan]]), np.array([t]), t, np.array([T_prev]))
        c = s2._coefficients(start, end, np.array([T_prev]))
        tau = np.linspace(0, T_prev, 33)
        vel = sum(c[m, 0] * m * tau ** (m - 1) for m in range(1, 8))
        acc = sum(c[m, 0] * m * (m - 1) * tau ** (m - 2) for m in range(2, 8))
        assert np.max(np.abs(vel)) > max(V, abs(v0)) * 1.02 or np.max(np.abs(acc)) > A * 1.02


def test_a_goto_while_still_accelerating_does_not_run_away():
    """Set-points that arrive while the reference is still accelerating (a goto during the take-off climb,
    a second goto while the first is under way): with lengthening alone a third of these joins ran away
    (a 74 s join that climbed to 1161 m; NaN further on), since the start's velocity and acceleration
    carried over a long 7th-order join diverge. Every one stays finite, within a few metres of the
    set-points' box, and within 2.5 x the speed bounds (the start's own speed may exceed them)."""
    rng = np.random.default_rng(0)
    limits = ShapingLimits()
    for _ in range(60):
        s = SmoothTarget([0.0, 0.0, 0.0], limits)
        s.set_target(0.0, x=[0.0, 0.0, rng.uniform(0.5, 5.0)])
        t = rng.uniform(0.05, 2.0)
        s.set_target(t, x=[*rng.uniform(-10.0, 10.0, 2), rng.uniform(0.5, 5.0)])
        if rng.random() < 0.5:
            t += rng.uniform(0.05, 2.0)
            s.set_target(t, x=[*rng.uniform(-10.0, 10.0, 2), rng.uniform(0.5, 5.0)])
        ts = np.linspace(0.0, 120.0, 601)
        x = np.array([s(ti)[0] for ti in ts])
        v = np.array([s(ti)[1] for ti in ts])
        assert np.all(np.isfinite(x)) and np.all(np.isfinite(v))
        assert np.max(np.abs(x[:, :2])) < 15.0 and -3.0 < x[:, 2].min() and x[:, 2].max() < 8.0
        assert np.max(np.abs(v) / np.array(limits.v_max)) < 2.5
