"""Issue 16 pieces: the ground-camera outage (a scenario option) and the consistency of the
pose estimate in the evaluation (NEES against the ground-truth oracle)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from scipy.spatial.distance import mahalanobis
from scipy.stats import chi2

from fitorobot_msgs_py import LocalizerDiagnostics, nanoseconds_from_time
from fitorobot_nav.app.cli import main
from fitorobot_nav.app.launch import RunOptions, build_graph, load_config, run
from fitorobot_nav.core.metrics import (
    TWO_SIGMA_NEES_POSITION,
    chi2_interval_95,
    chi2_ppf,
    nees,
    nees_stats,
    run_metrics,
)
from fitorobot_nav.core.models import wrap_angle
from fitorobot_nav.core.sim.camera_rig import CameraRig, CameraRigParams, Scene, normalise_spans
from fitorobot_nav.core.sim.plant import PlantState
from fitorobot_nav.core.sim.textures import TextureParams, make_ground_texture, make_panorama
from fitorobot_nav.core.vision import VisualOdometry, VOParams
from fitorobot_nav.params import ConfigError, from_mapping


# ---------------------------------------------------------------------------- NEES
def test_chi2_quantiles_match_scipy():
    for dof in (1, 2):
        for p in (0.025, 0.5, 0.8647, 0.975):
            assert chi2_ppf(p, dof) == pytest.approx(chi2.ppf(p, dof), rel=1e-12, abs=1e-15)
        assert chi2_interval_95(dof) == pytest.approx((chi2.ppf(0.025, dof), chi2.ppf(0.975, dof)), rel=1e-12)
    assert TWO_SIGMA_NEES_POSITION == pytest.approx(chi2.ppf(1 - math.exp(-2), 2), rel=1e-12)
    with pytest.raises(ValueError):
        chi2_ppf(0.5, 3)


def _synthetic(n: int, scale: float, seed: int = 0):
    """Poses whose error is drawn from a known covariance per sample; the covariance reported
    is that one times ``scale`` (1: consistent; 0.1: over-confident)."""
    rng = np.random.default_rng(seed)
    sx, sy = rng.uniform(0.01, 0.2, n), rng.uniform(0.01, 0.2, n)
    rho = rng.uniform(-0.9, 0.9, n)
    vth = rng.uniform(1e-4, 0.05, n)
    covs = np.stack([np.array([[a * a, r * a * b], [r * a * b, b * b]]) for a, b, r in zip(sx, sy, rho)])
    err = np.stack([rng.multivariate_normal(np.zeros(2), c) for c in covs])
    true = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-math.pi, math.pi, n)])
    est = true.copy()
    est[:, :2] = true[:, :2] - err
    est[:, 2] = wrap_angle(true[:, 2] - rng.normal(0.0, np.sqrt(vth)))  # wraps across +-pi on some samples
    cov4 = scale * np.column_stack([covs[:, 0, 0], covs[:, 0, 1], covs[:, 1, 1], vth])
    return true, est, cov4


def test_nees_against_a_direct_mahalanobis_and_eigenvalues():
    true, est, cov4 = _synthetic(300, 1.0)
    out = nees(true, est, cov4)
    for k in range(0, 300, 7):
        p = np.array([[cov4[k, 0], cov4[k, 1]], [cov4[k, 1], cov4[k, 2]]])
        d = mahalanobis(true[k, :2], est[k, :2], np.linalg.inv(p))
        assert out["nees_position"][k] == pytest.approx(d * d, rel=1e-9)
        assert out["position_sigma_m"][k] == pytest.approx(math.sqrt(np.linalg.eigvalsh(p).max()), rel=1e-9)
        dth = math.remainder(true[k, 2] - est[k, 2], 2 * math.pi)
        assert out["nees_heading"][k] == pytest.approx(dth * dth / cov4[k, 3], rel=1e-9)


def test_consistent_gaussian_is_inside_95_pct_and_overconfident_is_not():
    true, est, cov4 = _synthetic(4000, 1.0, seed=1)
    ok = nees_stats(**{k: v for k, v in nees(true, est, cov4).items() if k != "position_sigma_m"})
    # consistent: 95 % inside by construction (measured 95.2 / 95.3 %; the share's sampling std is
    # 0.34 points at n = 4000), mean NEES = dof (measured 1.94 / 1.01), 2-sigma ellipse 86.5 %
    # (measured 86.5 %)
    assert 93.0 < ok["nees_position_inside_95_pct"] < 97.0
    assert 93.0 < ok["nees_heading_inside_95_pct"] < 97.0
    assert ok["nees_position_mean"] == pytest.approx(2.0, rel=0.1)
    assert ok["nees_heading_mean"] == pytest.approx(1.0, rel=0.1)
    assert 84.0 < ok["position_error_within_2sigma_pct"] < 89.0
    assert (ok["nees_samples"], ok["nees_skipped"]) == (4000, 0)
    bad = nees_stats(**{k: v for k, v in nees(true, est, cov4 / 10).items() if k != "position_sigma_m"})
    # covariance / 10 (over-confident): measured 31.3 % / 50.9 % inside, 18.4 % inside 2 sigma,
    # mean position NEES 19.4
    assert bad["nees_position_inside_95_pct"] < 70.0
    assert bad["nees_heading_inside_95_pct"] < 80.0
    assert bad["position_error_within_2sigma_pct"] < 45.0
    assert bad["nees_position_mean"] > 10.0


def test_zero_singular_and_non_finite_covariances_are_skipped_and_counted():
    true, est, cov4 = _synthetic(10, 1.0)
    cov4[0] = 0.0  # wheel odometry: no covariance
    cov4[1, :3] = [1.0, 1.0, 1.0]  # singular xy block
    cov4[2, 3] = np.nan
    cov4[3, 0] = -1.0  # not positive definite
    est[4] = np.nan  # no estimate yet: neither counted nor skipped
    out = nees(true, est, cov4)
    assert np.isnan(out["nees_position"][[0, 1, 3, 4]]).all() and np.isnan(out["nees_heading"][[0, 2, 4]]).all()
    assert np.isfinite(out["nees_position"][5:]).all() and np.isfinite(out["nees_heading"][5:]).all()
    s = nees_stats(out["nees_position"], out["nees_heading"], np.isfinite(est).all(axis=1))
    assert (s["nees_samples"], s["nees_skipped"]) == (5, 4)
    none = nees_stats(np.full(3, np.nan), np.full(3, np.nan))
    assert none["nees_samples"] == 0 and none["nees_skipped"] == 3 and none["nees_position_mean"] is None


def test_run_metrics_reports_nees_from_the_table_columns():
    true, est, cov4 = _synthetic(200, 1.0, seed=2)
    n = len(true)
    table = {"t": np.arange(n) * 0.05, "x_true": true[:, 0], "y_true": true[:, 1], "th_true": true[:, 2],
             "x_est": est[:, 0], "y_est": est[:, 1], "th_est": est[:, 2], "e_x": np.zeros(n), "e_y": np.zeros(n),
             "e_th": np.zeros(n), **{c: np.zeros(n) for c in ("slip_r_true", "slip_l_true", "slip_r_est",
                                                                "slip_l_est")},
             **nees(true, est, cov4)}
    loc = run_metrics(table, math.inf)["localization"]
    direct = np.array([mahalanobis(true[k, :2], est[k, :2], np.linalg.inv([[c[0], c[1]], [c[1], c[2]]])) ** 2
                       for k, c in enumerate(cov4)])
    lo, hi = chi2.ppf([0.025, 0.975], 2)
    assert loc["nees_position_mean"] == pytest.approx(direct.mean(), rel=1e-9)
    assert loc["nees_position_inside_95_pct"] == pytest.approx(100 * np.mean((direct >= lo) & (direct <= hi)))
    assert loc["nees_samples"] == n


# ---------------------------------------------------------------------------- outage
def test_outage_spans_are_checked_sorted_and_merged():
    assert normalise_spans([[10, 12], [3, 5], [4.5, 6], [6, 7]]) == ((3.0, 7.0), (10.0, 12.0))
    for bad in ([[5, 3]], [[-1, 2]], [[0, math.inf]], [[math.nan, 1]], [[1]], 5):
        with pytest.raises(ValueError, match="ground_outages"):
            normalise_spans(bad)
    with pytest.raises(ConfigError, match=r"plant\.cameras: ground_outages span \[3, 1\]"):
        from_mapping(CameraRigParams, {"ground_outages": [[3, 1]]}, where="plant.cameras")
    with pytest.raises(ConfigError, match="ground_outage_kind"):
        from_mapping(CameraRigParams, {"ground_outage_kind": "fog"}, where="plant.cameras")


@pytest.fixture(scope="module")
def scene():
    return Scene(make_ground_texture(TextureParams(terrain="gravel", size_px=1024)), make_panorama())


@pytest.mark.parametrize("kind", ["covered", "featureless"])
def test_blanked_frames_are_lost_to_the_existing_vo_and_the_rest_unchanged(scene, kind):
    vo = VOParams(method="vo-vc")
    params = CameraRigParams()
    rigs = [CameraRig(dataclasses.replace(params, ground_outages=o, ground_outage_kind=kind), vo.ground_camera,
                      vo.pan_camera, scene, 0.5) for o in ((), ((0.6, 1.2),))]
    rngs = [np.random.default_rng(3), np.random.default_rng(3)]
    odo = VisualOdometry(vo)
    lost = {}
    for k in range(10):
        st = PlantState(t=0.2 * k, pose=np.array([0.1 * k, 0.0, 0.0]), track_speed=np.full(2, 0.5),
                        sprocket_angle=np.zeros(2), slip=np.zeros(2))
        (g0, p0), (g1, p1) = (r.measure(st, g) for r, g in zip(rigs, rngs))
        assert np.array_equal(p0, p1)  # the pan camera is unaffected
        blank = 0.6 <= st.t < 1.2
        assert np.array_equal(g0, g1) != blank  # outside the outage the very same frames
        if blank:
            assert g1.std() < 3.0 and abs(g1.mean() - (4.0 if kind == "covered" else 128.0)) < 2.0
        res = odo.update(g1, p1, 0.2, predicted_forward_m=0.1, predicted_dtheta=0.0)
        lost[round(st.t, 1)] = res.ground_reject
    # the blanked frames (0.6, 0.8, 1.0) and the first one after them (matched against a blank
    # frame) are lost; every other frame is used
    assert [t for t, why in lost.items() if why == "lost"] == [0.6, 0.8, 1.0, 1.2]
    assert all(why == "" for t, why in lost.items() if t not in (0.0, 0.6, 0.8, 1.0, 1.2))
    assert rigs[1].blanked_frames == 3


def test_outage_run_loses_the_ground_frames_in_the_span_only():
    diags: list[tuple[float, str]] = []

    def tap(node):
        node.create_subscription(LocalizerDiagnostics, "/localiser/diagnostics",
                                 lambda m: diags.append((nanoseconds_from_time(m.header.stamp) / 1e9, m.ground_reject)))

    span = (3.0, 5.0)
    opts = RunOptions(controller="fl", localization="vo-vc", duration=7.0, seed=1, ground_camera_outages=(span,))
    cfg = load_config()
    # side by side: a twin of the main localiser and wheel odometry (which publishes no covariance)
    extras = {name: dataclasses.replace(cfg.localiser, method=m, odom_topic=f"/loc/{name}/odom",
                                        slip_topic=f"/loc/{name}/slip", diagnostics_topic=f"/loc/{name}/diagnostics")
              for name, m in (("twin", "vo-vc"), ("wheel", "wheel-odometry"))}
    r = run(opts, cfg, extra_nodes={"tap": tap}, extra_localisers=extras)
    inside = [why for t, why in diags if span[0] <= t < span[1]]
    assert len(inside) == 10 and all(why == "lost" for why in inside)  # 2 s at 5 frames/s
    # after the span, the frame at its end is matched against the last blank one: lost too;
    # every other frame outside is used (measured: none lost)
    outside = [(t, why) for t, why in diags if not span[0] <= t <= span[1] + 1e-6]
    assert len(outside) > 20 and [t for t, why in outside if why == "lost"] == [], diags
    assert [why for t, why in diags if abs(t - span[1]) < 1e-6] == ["lost"]
    assert r.summary["plant"]["ground_camera_outages"] == [list(span)]
    assert r.summary["plant"]["ground_outage_kind"] == "covered" and r.summary["plant"]["cameras_rendered"]
    assert r.summary["parameters"]["plant"]["cameras"]["ground_outages"] == [list(span)]
    # the NEES keys are in the localization block (vo-vc publishes its propagated covariance)
    loc = r.summary["localization"]
    assert loc["nees_samples"] > 100 and loc["nees_position_mean"] > 0
    json.dumps(r.summary, allow_nan=False)
    tb = r.table
    for col in ("nees_position", "nees_heading", "position_sigma_m"):
        np.testing.assert_allclose(tb[f"{col}@/loc/twin/odom"], tb[col], rtol=1e-12, equal_nan=True)
        assert np.isnan(tb[f"{col}@/loc/wheel/odom"]).all()
    np.testing.assert_allclose(tb["cov@/loc/twin/odom"][:, 3], tb["odom_var_th"], rtol=1e-12, equal_nan=True)
    def sigma(t):
        return float(tb["position_sigma_m"][np.argmin(np.abs(tb["t"] - t))])

    # the VO's covariance grows while it coasts on the encoders: 0.013 -> 0.082 m over the span,
    # against 0.010 -> 0.013 m over the 2 s before (without the outage 0.013 -> 0.023 m)
    assert sigma(5.0) - sigma(3.0) > 5 * (sigma(3.0) - sigma(1.0))
    # the localiser is not told: nothing of the outage reaches its parameters
    graph = build_graph(opts, load_config())
    spec = {n.name: n for n in graph.nodes}
    assert "outage" not in json.dumps(spec["localiser"].parameters)
    assert spec["plant"].parameters["cameras"]["ground_outages"] == [list(span)]


@pytest.mark.parametrize("value, shown", [("5:3", "[5, 3]"), ("-1:2", "[-1, 2]"), ("0:nan", "[0, nan]"),
                                          ("ten:12", "'ten:12'")])
def test_a_bad_outage_exits_2_naming_the_key_and_value(tmp_path, capsys, value, shown):
    assert main(["run", f"--ground-camera-outage={value}", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--ground-camera-outage" in err[0] and shown in err[0], err
    assert "START" in err[0] or "start_s < end_s" in err[0]
    assert not (tmp_path / "o").exists()
