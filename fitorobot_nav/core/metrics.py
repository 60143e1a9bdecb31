"""Evaluation metrics: tracking errors (2.9) against the true pose, localisation
errors of the estimate, the consistency of its covariance (NEES), and the book's per-leg
relative error (Chapter 3). Every comparison is with the true pose: the ground-truth oracle
the evaluation reads (no estimator does)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fitorobot_nav.core.models import wrap_angle


@dataclass(frozen=True)
class StateBox:
    """The state constraint set E of (2.31) used to count violations (Section 5.4 values)."""

    ex_max: float = 0.5
    ey_max: float = 0.5
    eth_max_deg: float = 20.0

    def violations(self, errors: np.ndarray) -> int:
        e = np.asarray(errors)
        bad = (np.abs(e[:, 0]) > self.ex_max) | (np.abs(e[:, 1]) > self.ey_max) | (
            np.abs(np.degrees(e[:, 2])) > self.eth_max_deg)
        return int(np.sum(bad))


def tracking_stats(errors: np.ndarray) -> dict[str, float]:
    """Mean, std and mean-absolute of e_x, e_y (m) and e_theta (deg), as the book reports."""
    e = np.asarray(errors, dtype=float)
    ex, ey, eth = e[:, 0], e[:, 1], np.degrees(e[:, 2])
    return {
        "mean_ex_m": float(np.mean(ex)), "std_ex_m": float(np.std(ex)),
        "mean_ey_m": float(np.mean(ey)), "std_ey_m": float(np.std(ey)),
        "mean_eth_deg": float(np.mean(eth)), "std_eth_deg": float(np.std(eth)),
        "mean_abs_ex_m": float(np.mean(np.abs(ex))), "mean_abs_ey_m": float(np.mean(np.abs(ey))),
        "mean_abs_eth_deg": float(np.mean(np.abs(eth))), "max_abs_ey_m": float(np.max(np.abs(ey))),
    }


def path_length(xy: np.ndarray) -> float:
    d = np.diff(np.asarray(xy, dtype=float)[:, :2], axis=0)
    return float(np.sum(np.hypot(d[:, 0], d[:, 1])))


def localization_stats(true_pose: np.ndarray, est_pose: np.ndarray) -> dict[str, float]:
    t, e = np.asarray(true_pose), np.asarray(est_pose)
    pos_err = np.hypot(t[:, 0] - e[:, 0], t[:, 1] - e[:, 1])
    dist = path_length(t)
    head = np.abs(np.degrees(wrap_angle(t[:, 2] - e[:, 2])))
    return {
        "mean_position_error_m": float(np.mean(pos_err)),
        "final_position_error_m": float(pos_err[-1]),
        "relative_error_pct": float(100.0 * pos_err[-1] / dist) if dist > 0 else 0.0,
        "mean_abs_heading_error_deg": float(np.mean(head)),
    }


# The pose covariance columns of the evaluation table (/odom's 6x6 row-major covariance at
# indices 0, 1, 7 and 35) and the consistency columns computed from them.
COV_COLUMNS = ("odom_cov_xx", "odom_cov_xy", "odom_cov_yy", "odom_var_th")
NEES_COLUMNS = ("nees_position", "nees_heading", "position_sigma_m")
# the true position error inside the 2-sigma ellipse: NEES <= chi2.ppf(1 - exp(-2), 2) = 4
TWO_SIGMA_NEES_POSITION = 4.0


def chi2_ppf(p: float, dof: int) -> float:
    """Quantile of the chi-square distribution with 1 or 2 degrees of freedom, in closed form:
    chi2(2) is the exponential of mean 2, chi2(1) the square of a standard normal (tests check
    both against scipy.stats.chi2.ppf; importing scipy.stats would cost every run ~0.9 s)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), got {p}")
    if dof == 2:
        return -2.0 * math.log1p(-p)
    if dof == 1:
        return NormalDist().inv_cdf(0.5 + 0.5 * p) ** 2
    raise ValueError(f"dof must be 1 or 2, got {dof}")


def chi2_quantile(p: float, dof: int) -> float:
    """Quantile of the chi-square distribution of any dof: 1 and 2 by :func:`chi2_ppf`; from 30 on
    Wilson and Hilferty's cube-root normal approximation (relative error below 1e-3 there, below
    2e-6 from 1000 on: a run's ANEES interval has N x dof degrees of freedom); in between scipy's
    inverse incomplete gamma function. Tests check it against scipy.stats.chi2.ppf; importing
    scipy.special (~0.8 s) for every run would cost more than the run's evaluation."""
    if not (isinstance(dof, int) and dof >= 1):
        raise ValueError(f"dof must be a whole number >= 1, got {dof}")
    if dof <= 2:
        return chi2_ppf(p, dof)
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), got {p}")
    if dof >= 30:
        a = 2.0 / (9.0 * dof)
        return dof * (1.0 - a + NormalDist().inv_cdf(p) * math.sqrt(a)) ** 3
    from scipy.special import gammaincinv  # a few dof only (tiny runs): not on a run's usual path

    return 2.0 * float(gammaincinv(0.5 * dof, p))


def anees_test(nees: NDArray[np.float64], dof: int) -> dict[str, Any]:
    """Bar-Shalom's consistency tests of ``dof``-dimensional NEES samples (Bar-Shalom, Li and
    Kirubarajan 2001, Section 5.4.2):

    - ANEES: the average NEES over the N samples and its two-sided 95 % interval
      [chi2.ppf(0.025, N dof), chi2.ppf(0.975, N dof)] / N (the interval assumes independent
      samples: a run's samples are correlated in time, so it is narrower than their spread
      warrants, a strict test);
    - the per-sample one-sided share: the share [%] of samples with NEES <= chi2.ppf(0.95, dof)
      (95 % expected; an over-confident filter has fewer, an under-confident one more);
    - the median NEES (chi2.ppf(0.5, dof) expected: 1.386 for 2 dof, 0.455 for 1), robust to a
      few large outliers that dominate the average."""
    x = np.asarray(nees, dtype=float)
    n = int(x.size)
    if n == 0:
        return {"anees": None, "anees_interval_95": None, "anees_inside": None, "one_sided_95_pct": None, "median": None}
    lo, hi = chi2_quantile(0.025, n * dof) / n, chi2_quantile(0.975, n * dof) / n
    mean = float(np.mean(x))
    return {"anees": mean, "anees_interval_95": [lo, hi], "anees_inside": bool(lo <= mean <= hi),
            "one_sided_95_pct": float(100.0 * np.mean(x <= chi2_ppf(0.95, dof))), "median": float(np.median(x))}


def chi2_interval_95(dof: int) -> tuple[float, float]:
    """The two-sided 95 % interval [chi2.ppf(0.025), chi2.ppf(0.975)] of ``dof`` degrees of freedom."""
    return chi2_ppf(0.025, dof), chi2_ppf(0.975, dof)


def nees(true_pose: NDArray[np.float64], est_pose: NDArray[np.float64],
         cov: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
    """Per sample: the position NEES ``e^T P^-1 e`` (e = true - estimated x, y; P the xy block),
    the heading NEES ``wrap(th_true - th_est)^2 / var_th`` and ``position_sigma_m``, the square
    root of P's largest eigenvalue (the 1-sigma bound along the worst axis). ``cov`` holds the
    columns of :data:`COV_COLUMNS`. NaN where the estimate or its covariance is missing,
    non-finite or not positive definite (a localiser that publishes no covariance)."""
    t, e = np.asarray(true_pose, dtype=float), np.asarray(est_pose, dtype=float)
    c = np.asarray(cov, dtype=float).reshape(-1, 4)
    xx, xy, yy, vth = c[:, 0], c[:, 1], c[:, 2], c[:, 3]
    ex, ey = t[:, 0] - e[:, 0], t[:, 1] - e[:, 1]
    eth = wrap_angle(t[:, 2] - e[:, 2])
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        det = xx * yy - xy * xy
        # positive definite, and not singular to rounding (|correlation| < 1 - 1e-12)
        pos_ok = (np.isfinite(ex) & np.isfinite(ey) & np.isfinite(c[:, :3]).all(axis=1) & (xx > 0) & (yy > 0)
                  & (det > 1e-12 * xx * yy))
        head_ok = np.isfinite(eth) & np.isfinite(vth) & (vth > 0)
        n_pos = (yy * ex * ex - 2.0 * xy * ex * ey + xx * ey * ey) / det
        sigma = np.sqrt(0.5 * (xx + yy) + np.sqrt((0.5 * (xx - yy)) ** 2 + xy * xy))
        n_head = eth * eth / vth
    return {"nees_position": np.where(pos_ok, n_pos, np.nan), "nees_heading": np.where(head_ok, n_head, np.nan),
            "position_sigma_m": np.where(pos_ok, sigma, np.nan)}


def nees_stats(nees_position: NDArray[np.float64], nees_heading: NDArray[np.float64],
               has_estimate: NDArray[np.bool_] | None = None) -> dict[str, Any]:
    """Summary of the per-sample NEES: means, the share [%] inside the two-sided 95 %
    chi-square intervals (2 and 1 degrees of freedom) and the share whose true position error
    is inside the 2-sigma ellipse; then Bar-Shalom's tests (:func:`anees_test`) for position and
    heading: ``nees_X_anees_interval_95`` (the two-sided 95 % interval of the average NEES,
    ``nees_X_mean``, for the run's sample count) and ``nees_X_anees_inside``, the per-sample
    one-sided share ``nees_X_one_sided_95_pct`` and ``nees_X_median``. Counted: samples with both a position and a heading NEES
    (``nees_samples``); ``nees_skipped``: samples with an estimate (``has_estimate``; default
    all) but a missing, zero, singular or non-finite covariance. None without counted samples."""
    npos, nh = np.asarray(nees_position, dtype=float), np.asarray(nees_heading, dtype=float)
    has = np.ones(len(npos), dtype=bool) if has_estimate is None else np.asarray(has_estimate, dtype=bool)
    ok = has & np.isfinite(npos) & np.isfinite(nh)
    n = int(np.sum(ok))
    out: dict[str, Any] = {"nees_samples": n, "nees_skipped": int(np.sum(has & ~ok))}
    if n == 0:
        return {**out, "nees_position_mean": None, "nees_heading_mean": None, "nees_position_inside_95_pct": None,
                "nees_heading_inside_95_pct": None, "position_error_within_2sigma_pct": None,
                **_bar_shalom(np.zeros(0), np.zeros(0))}
    p, h = npos[ok], nh[ok]
    (p_lo, p_hi), (h_lo, h_hi) = chi2_interval_95(2), chi2_interval_95(1)
    return {**out, "nees_position_mean": float(np.mean(p)), "nees_heading_mean": float(np.mean(h)),
            "nees_position_inside_95_pct": float(100.0 * np.mean((p >= p_lo) & (p <= p_hi))),
            "nees_heading_inside_95_pct": float(100.0 * np.mean((h >= h_lo) & (h <= h_hi))),
            "position_error_within_2sigma_pct": float(100.0 * np.mean(p <= TWO_SIGMA_NEES_POSITION)),
            **_bar_shalom(p, h)}


def _bar_shalom(p: NDArray[np.float64], h: NDArray[np.float64]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, x, dof in (("position", p, 2), ("heading", h, 1)):
        t = anees_test(x, dof)
        out.update({f"nees_{name}_anees_interval_95": t["anees_interval_95"], f"nees_{name}_anees_inside": t["anees_inside"],
                    f"nees_{name}_one_sided_95_pct": t["one_sided_95_pct"], f"nees_{name}_median": t["median"]})
    return out


def leg_relative_error(true_xy: np.ndarray, est_xy: np.ndarray, legs: np.ndarray) -> dict[str, object]:
    """The book's per-part method (Section 3.3.2): for each part of the trajectory the
    Euclidean distance between the estimated and the true displacement from the part's
    first to its last sample; the relative error is their sum over the distance travelled (%)."""
    t, e, legs = np.asarray(true_xy)[:, :2], np.asarray(est_xy)[:, :2], np.asarray(legs)
    errs, lengths = [], []
    for leg in np.unique(legs):
        idx = np.nonzero(legs == leg)[0]
        i0, i1 = int(idx[0]), int(idx[-1])
        if i0 > 0:
            i0 -= 1  # a part starts where the previous one ended
        errs.append(float(np.hypot(*((e[i1] - e[i0]) - (t[i1] - t[i0])))))
        lengths.append(path_length(t[i0:i1 + 1]))
    total = float(sum(lengths))
    return {"part_errors_m": errs, "part_lengths_m": lengths,
            "relative_error_pct": 100.0 * float(sum(errs)) / total if total > 0 else 0.0}


def run_metrics(table: Mapping[str, np.ndarray], plan_duration: float, box: StateBox | None = None) -> dict[str, Any]:
    """The summary's metric blocks from the evaluation table (columns of the evaluation node).

    Tracking errors (2.9) are against the true pose over the plan's span (the tail after the
    plan only holds the end pose); localisation compares the estimate with the truth
    wherever the estimate exists.
    """
    active = table["t"] <= plan_duration
    errors = np.column_stack([table["e_x"], table["e_y"], table["e_th"]])[active]
    true_pose = np.column_stack([table["x_true"], table["y_true"], table["th_true"]])
    est_pose = np.column_stack([table["x_est"], table["y_est"], table["th_est"]])
    ok = np.all(np.isfinite(est_pose), axis=1)
    consistency = nees_stats(table["nees_position"], table["nees_heading"], ok) if "nees_position" in table else {}
    return {
        "distance_m": path_length(true_pose),
        "tracking": tracking_stats(errors),
        "localization": {**localization_stats(true_pose[ok], est_pose[ok]), **consistency} if ok.any() else {},
        "slip": {
            "true_mean_right_pct": float(100 * np.mean(table["slip_r_true"])),
            "true_mean_left_pct": float(100 * np.mean(table["slip_l_true"])),
            "estimated_mean_pct": float(100 * np.mean(0.5 * (table["slip_r_est"] + table["slip_l_est"]))),
            **slip_error_stats(table),
        },
        "state_violations": (box or StateBox()).violations(errors),
        "plant": lateral_stats(table),
    }


def slip_error_stats(table: Mapping[str, np.ndarray], after_s: float = 5.0, min_track_speed: float = 0.05,
                     sign_min: float = 0.01) -> dict[str, float | None]:
    """Estimated against true slip per track (the evaluation's comparison; no estimator reads
    the truth): the mean absolute error [percentage points] after ``after_s`` over the samples
    where that track moves (|rho omega_j| >= ``min_track_speed``: at rest slip (2.1) is
    undefined and the plant reports 0), and the share of those samples with |true| >=
    ``sign_min`` whose estimate has the true sign (the inner track's skid)."""
    out: dict[str, float | None] = {}
    if "v_r_meas" not in table:
        return out
    t = np.asarray(table["t"])
    for side, j in (("right", "r"), ("left", "l")):
        tr, es = np.asarray(table[f"slip_{j}_true"]), np.asarray(table[f"slip_{j}_est"])
        m = (t >= after_s) & (np.abs(np.asarray(table[f"v_{j}_meas"])) >= min_track_speed)
        out[f"mae_{side}_pp"] = float(100 * np.mean(np.abs(es[m] - tr[m]))) if m.any() else None
        sg = m & (np.abs(tr) >= sign_min)
        out[f"sign_ok_{side}"] = float(np.mean(np.sign(es[sg]) == np.sign(tr[sg]))) if sg.any() else None
    return out


def lateral_stats(table: Mapping[str, np.ndarray], min_speed: float = 0.1) -> dict[str, float]:
    """Lateral skid of the true motion: mean |v_y| and the largest sideslip angle
    atan2(v_y, v_x) (the angle between heading and velocity) while moving faster than
    ``min_speed``."""
    if "v_y_true" not in table or len(table["v_y_true"]) == 0:
        return {"mean_abs_lateral_velocity_mps": 0.0, "max_abs_sideslip_deg": 0.0}
    vx, vy = np.asarray(table["v_x_true"]), np.asarray(table["v_y_true"])
    moving = np.hypot(vx, vy) > min_speed
    side = np.degrees(np.arctan2(vy[moving], np.abs(vx[moving]))) if moving.any() else np.zeros(1)
    return {"mean_abs_lateral_velocity_mps": float(np.mean(np.abs(vy))),
            "max_abs_sideslip_deg": float(np.max(np.abs(side)))}


def project_on_path(true_pose: np.ndarray, path: np.ndarray, window_back_m: float = 0.5,
                    window_ahead_m: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per sample: the cross-track error (signed distance to the path, left positive), the
    heading error to the path's tangent and the arc length reached. Each sample projects onto
    the path segments within [-window_back_m, +window_ahead_m] of arc length around the
    previous projection, so a route that crosses itself is followed in order."""
    q = np.asarray(true_pose, dtype=float)
    p = np.asarray(path, dtype=float)
    seg = np.diff(p[:, :2], axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    s0 = np.concatenate([[0.0], np.cumsum(seg_len)])
    tangent = np.arctan2(seg[:, 1], seg[:, 0])
    ct, he, prog = np.zeros(len(q)), np.zeros(len(q)), np.zeros(len(q))
    s_prev = 0.0
    for i, (x, y, th) in enumerate(q):
        lo = max(int(np.searchsorted(s0, s_prev - window_back_m, side="right")) - 1, 0)
        hi = min(max(int(np.searchsorted(s0, s_prev + window_ahead_m, side="right")), lo + 1), len(seg))
        a, d, ln = p[lo:hi, :2], seg[lo:hi], seg_len[lo:hi]
        u = np.clip(((x - a[:, 0]) * d[:, 0] + (y - a[:, 1]) * d[:, 1]) / np.maximum(ln * ln, 1e-12), 0.0, 1.0)
        dist = np.hypot(x - (a[:, 0] + u * d[:, 0]), y - (a[:, 1] + u * d[:, 1]))
        k = int(np.argmin(dist))
        j = lo + k
        cross = d[k, 0] * (y - a[k, 1]) - d[k, 1] * (x - a[k, 0])
        ct[i] = float(dist[k]) * (1.0 if cross >= 0 else -1.0)
        he[i] = float(np.arctan2(np.sin(th - tangent[j]), np.cos(th - tangent[j])))
        s_prev = float(s0[j] + u[k] * ln[k])
        prog[i] = s_prev
    return ct, he, prog


def path_following_stats(t: np.ndarray, true_pose: np.ndarray, path: np.ndarray,
                         xy_tolerance: float = 0.25) -> dict[str, Any]:
    """Path-following figures of the true motion against the geometric path (n, 3) (issue 24,
    docs/nav2.md): cross-track error and heading error (:func:`project_on_path`) from the start
    until the goal is reached (or the end); the time to the goal, the first sample within
    ``xy_tolerance`` of the path's end once the projection is within 1 m of the end (routes
    may pass near their own end earlier); the final position and heading errors; the outcome."""
    t = np.asarray(t, dtype=float)
    q = np.asarray(true_pose, dtype=float)
    p = np.asarray(path, dtype=float)
    ct, he, prog = project_on_path(q, p)
    total = float(np.sum(np.hypot(*np.diff(p[:, :2], axis=0).T)))
    near = (prog >= total - 1.0) & (np.hypot(q[:, 0] - p[-1, 0], q[:, 1] - p[-1, 1]) <= xy_tolerance)
    hit = np.nonzero(near)[0]
    t_goal = float(t[hit[0]]) if len(hit) else None
    sel = slice(0, int(hit[0]) + 1 if len(hit) else len(q))
    act = np.abs(ct[sel])
    final = q[-1]
    return {
        "mean_abs_cross_track_m": float(np.mean(act)),
        "p95_abs_cross_track_m": float(np.percentile(act, 95)),
        "max_abs_cross_track_m": float(np.max(act)),
        "mean_abs_heading_error_deg": float(np.degrees(np.mean(np.abs(he[sel])))),
        "time_to_goal_s": t_goal,
        "goal_reached": t_goal is not None,
        "outcome": "goal_reached" if t_goal is not None else "timed_out",
        "final_position_error_m": float(math.hypot(final[0] - p[-1, 0], final[1] - p[-1, 1])),
        "final_heading_error_deg": float(np.degrees(abs(math.atan2(math.sin(final[2] - p[-1, 2]),
                                                                   math.cos(final[2] - p[-1, 2]))))),
        "progress_m": float(prog[-1]),
        "path_length_m": total,
    }
