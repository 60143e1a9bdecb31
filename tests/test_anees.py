"""Bar-Shalom's consistency tests (core/metrics.py anees_test, issue 26): the chi-square quantiles
against scipy, and the ANEES of a simulated consistent Kalman filter inside its interval, of an
over-confident one outside."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from fitorobot_nav.core.estimation.kalman import LinearGaussian
from fitorobot_nav.core.metrics import anees_test, chi2_quantile, nees_stats


@pytest.mark.parametrize("dof", [1, 2, 3, 5, 10, 29, 30, 100, 1000, 3000])
def test_chi2_quantiles_match_scipy(dof: int) -> None:
    # closed forms (1, 2), scipy.special (3-29) exact; Wilson-Hilferty from 30: measured worst
    # relative error 7.3e-4 (dof 30, p 0.025), 1.7e-6 at dof 1000
    for p in (0.025, 0.5, 0.95, 0.975):
        assert chi2_quantile(p, dof) == pytest.approx(float(chi2.ppf(p, dof)), rel=2e-3)


def _final_nees(runs: int, steps: int, scale: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Independent Monte Carlo runs of a 2-D random walk observed in noise, each filtered by the
    core's LinearGaussian; the NEES of the final position (2 dof) and of its first coordinate
    (1 dof) with the covariance the filter reports times ``scale`` (1: consistent)."""
    rng = np.random.default_rng(seed)
    q, r = 0.01, 0.04
    F, Q, H, R = np.eye(2), q * np.eye(2), np.eye(2), r * np.eye(2)
    n2, n1 = [], []
    for _ in range(runs):
        x_true = rng.normal(0.0, 1.0, 2)
        kf = LinearGaussian(np.zeros(2), np.eye(2))
        for _ in range(steps):
            x_true = x_true + rng.normal(0.0, np.sqrt(q), 2)
            kf.predict(F @ kf.x, F, Q)
            z = x_true + rng.normal(0.0, np.sqrt(r), 2)
            nu, S, _ = kf.innovation(z, H @ kf.x, H, R)
            kf.update(nu, S, H, R)
        e, P = x_true - kf.x, scale * kf.P
        n2.append(float(e @ np.linalg.solve(P, e)))
        n1.append(float(e[0] ** 2 / P[0, 0]))
    return np.array(n2), np.array(n1)


def test_anees_of_a_consistent_filter_is_inside_its_interval_and_an_overconfident_one_outside() -> None:
    n2, n1 = _final_nees(300, 20, 1.0, seed=4)
    pos, head = anees_test(n2, 2), anees_test(n1, 1)
    # 300 samples: the intervals are [1.78, 2.23] (2 dof) and [0.85, 1.17] (1 dof); measured ANEES
    # 2.02 and 0.98, one-sided shares 96.3 / 94.7 %, medians 1.41 / 0.45
    assert pos["anees_inside"] and head["anees_inside"]
    assert pos["anees_interval_95"] == pytest.approx([chi2.ppf(0.025, 600) / 300, chi2.ppf(0.975, 600) / 300], rel=1e-3)
    assert 92.0 < pos["one_sided_95_pct"] < 98.5 and 92.0 < head["one_sided_95_pct"] < 98.5
    assert pos["median"] == pytest.approx(chi2.ppf(0.5, 2), rel=0.2) and head["median"] == pytest.approx(chi2.ppf(0.5, 1), rel=0.3)
    # the same errors with the covariance a third of the filter's: ANEES x3, outside (measured 6.05 /
    # 2.94, one-sided 65.7 / 73.0 %)
    o2, o1 = _final_nees(300, 20, 1.0 / 3.0, seed=4)
    over_p, over_h = anees_test(o2, 2), anees_test(o1, 1)
    assert not over_p["anees_inside"] and not over_h["anees_inside"]
    assert over_p["anees"] > over_p["anees_interval_95"][1] and over_p["one_sided_95_pct"] < 80.0
    # under-confident (covariance x3): outside on the low side (measured 0.67)
    u2, _ = _final_nees(300, 20, 3.0, seed=4)
    under = anees_test(u2, 2)
    assert not under["anees_inside"] and under["anees"] < under["anees_interval_95"][0]


def test_nees_stats_reports_the_tests_for_position_and_heading() -> None:
    n2, n1 = _final_nees(100, 10, 1.0, seed=7)
    s = nees_stats(n2, n1)
    t2, t1 = anees_test(n2, 2), anees_test(n1, 1)
    assert s["nees_position_mean"] == pytest.approx(t2["anees"]) and s["nees_heading_mean"] == pytest.approx(t1["anees"])
    assert s["nees_position_anees_interval_95"] == t2["anees_interval_95"]
    assert s["nees_heading_one_sided_95_pct"] == t1["one_sided_95_pct"] and s["nees_heading_median"] == t1["median"]
    empty = nees_stats(np.full(3, np.nan), np.full(3, np.nan))
    assert empty["nees_position_anees_inside"] is None and empty["nees_heading_median"] is None


def test_a_consistent_filter_with_an_unobservable_constant_fails_the_per_run_interval() -> None:
    """Why a single run's time-averaged ANEES is not a test of a filter whose error is one random
    constant integrated (the circle's heading: the gyro's turn-on bias and the compass's scale, only
    their combination observed on a constant-rate turn, docs/localisation.md): a heading driven by
    an unknown constant rate b ~ N(0, s^2), the filter consistent (it carries b's variance, nothing
    measures b). Each run's 700 samples share one draw of b, so its ANEES is about b^2 / s^2, a
    chi-square(1) draw, and falls inside Bar-Shalom's independent-sample interval [0.90, 1.11] on few
    runs; across the runs at each time (his Monte Carlo form) the ANEES is inside its interval."""
    rng = np.random.default_rng(11)
    runs, steps, dt, s_b, q = 200, 700, 0.05, 1e-3, 1e-8
    per_run, nees_t = [], np.zeros((runs, steps))
    for i in range(runs):
        b = rng.normal(0.0, s_b)
        kf = LinearGaussian(np.zeros(2), np.diag([0.0, s_b * s_b]))  # (heading, rate); the true heading starts at 0
        th, F = 0.0, np.array([[1.0, dt], [0.0, 1.0]])
        for k in range(steps):
            th += b * dt + rng.normal(0.0, np.sqrt(q))
            kf.predict(F @ kf.x, F, np.diag([q, 0.0]))
            nees_t[i, k] = (th - kf.x[0]) ** 2 / kf.P[0, 0]
        per_run.append(anees_test(nees_t[i], 1)["anees_inside"])
    mc = nees_t.mean(axis=0)
    lo, hi = chi2.ppf(0.025, runs) / runs, chi2.ppf(0.975, runs) / runs
    # measured: 9.0 % of the runs inside the per-run interval; the Monte Carlo ANEES inside at
    # 100 % of the times (its mean over the times 0.95)
    assert np.mean(per_run) < 0.25
    assert np.mean((mc >= lo) & (mc <= hi)) > 0.85 and 0.85 < mc.mean() < 1.15
