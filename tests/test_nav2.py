"""Nav2's Regulated Pure Pursuit and MPPI (issue 24): RPP against hand-computed carrots,
curvatures and regulated speeds; MPPI's pieces against scipy, closed forms and direct ports
of Nav2's loops."""

import math

import numpy as np
import pytest
from scipy.signal import savgol_coeffs

from fitorobot_nav.core.control import mppi, rpp
from fitorobot_nav.core.control.path_follow import GoalChecker, GoalTolerance, path_from_poses
from fitorobot_nav.core.models import RobotParams

ROBOT = RobotParams()


def straight(y0: float, length: float = 5.0, x0: float = -1.0) -> np.ndarray:
    xs = np.linspace(x0, x0 + length, 400)
    return path_from_poses(np.column_stack([xs, np.full_like(xs, y0)]))


def circle(radius: float, arc: float = 3.0) -> np.ndarray:
    """A left circle through the origin, tangent to the x axis there (centre (0, R))."""
    phi = np.linspace(-0.3, arc, 2000)
    return path_from_poses(np.column_stack([radius * np.sin(phi), radius * (1 - np.cos(phi))]))


def controller(path: np.ndarray, **kw: object) -> rpp.RegulatedPurePursuit:
    c = rpp.RegulatedPurePursuit(ROBOT, rpp.RppParams(**kw))  # type: ignore[arg-type]
    c.set_plan(path)
    return c


# ----------------------------------------------------------------------------- RPP


def test_rpp_carrot_curvature_and_curvature_regulation_on_a_straight():
    # path y = 0.3 ahead of a robot at the origin: the circle of L = 0.6 cuts it at
    # x = sqrt(0.36 - 0.09); kappa = 2 * 0.3 / 0.36; r = 0.6 < 0.9: v = 0.5 * 0.6 / 0.9
    c = controller(straight(0.3))
    v, w, status, d = c.command(np.zeros(3), 0.0, 0.0)
    assert status == "ok"
    assert (d["carrot_x"], d["carrot_y"]) == pytest.approx((math.sqrt(0.27), 0.3), abs=1e-9)
    assert d["curvature"] == pytest.approx(0.6 / 0.36, abs=1e-9)
    assert v == pytest.approx(0.5 * 0.6 / 0.9, abs=1e-9) and w == pytest.approx(v * 0.6 / 0.36, abs=1e-9)


def test_rpp_speed_floor_and_no_regulation_above_the_min_radius():
    # y = 0.1: kappa = 0.2 / 0.36 = 0.556, r = 1.8 > 0.9: v = desired 0.5
    v, _, _, d = controller(straight(0.1)).command(np.zeros(3), 0.0, 0.0)
    assert d["curvature"] == pytest.approx(0.2 / 0.36) and v == pytest.approx(0.5)
    # y = 0.42 (the carrot 44.4 deg off, inside rotate_to_heading_min_angle): kappa = 0.84 / 0.36,
    # r = 0.429, v = 0.5 * 0.429 / 0.9 = 0.238, floored at regulated_linear_scaling_min_speed 0.25
    v, w, status, d = controller(straight(0.42)).command(np.zeros(3), 0.0, 0.0)
    assert status == "ok" and d["curvature"] == pytest.approx(0.84 / 0.36)
    assert v == pytest.approx(0.25) and w == pytest.approx(0.25 * 0.84 / 0.36)


@pytest.mark.parametrize("radius,v_expected", [(2.75, 0.5), (0.6, 0.5 * 0.6 / 0.9)])
def test_rpp_on_a_circle_the_curvature_is_the_circles(radius, v_expected):
    # on the circle, the carrot at chord L: y = L^2 / (2R), kappa = 2y / L^2 = 1/R (the
    # polygon of 0.05 m poses cuts inside the arc by s^2 / (8R), under 0.6 mm)
    c = controller(circle(radius))
    v, w, status, d = c.command(np.zeros(3), 0.0, 0.0)
    y = 0.36 / (2 * radius)
    assert status == "ok"
    assert d["carrot_y"] == pytest.approx(y, abs=2e-3) and d["carrot_x"] == pytest.approx(math.sqrt(0.36 - y * y), abs=2e-3)
    assert d["curvature"] == pytest.approx(1 / radius, rel=5e-3)
    assert v == pytest.approx(v_expected, rel=5e-3) and w == pytest.approx(v / radius, rel=1e-2)


def test_rpp_velocity_scaled_lookahead_and_approach_scaling():
    c = controller(straight(0.0), use_velocity_scaled_lookahead_dist=True)
    assert c.lookahead(0.4) == pytest.approx(0.6) and c.lookahead(0.1) == pytest.approx(0.3)
    assert c.lookahead(2.0) == pytest.approx(0.9)
    # the path ends 0.4 m ahead: remaining 0.4 < 0.6, v = 0.5 * 0.4 / 0.6
    p = path_from_poses(np.column_stack([np.linspace(-0.2, 0.4, 50), np.zeros(50)]))
    v, w, status, _ = controller(p).command(np.zeros(3), 0.0, 0.0)
    assert status == "ok" and v == pytest.approx(0.5 * 0.4 / 0.6, abs=1e-9) and w == 0.0


def test_rpp_rotates_in_place_towards_a_path_behind_and_at_the_goal():
    # the path runs along +y from (0, 0.3): the carrot is 60 deg off the heading, > 0.785 rad
    ys = np.linspace(0.3, 4.0, 100)
    c = controller(path_from_poses(np.column_stack([np.zeros_like(ys), ys])))
    v, w, status, _ = c.command(np.zeros(3), 0.0, 0.0)
    assert status == "rotate_to_path" and v == 0.0
    assert w == pytest.approx(3.2 * 0.05)  # accelerating from rest: max_angular_accel * dt
    # at the goal (the carrot within 0.25 m), rotate to the goal's heading: 0.3 rad left to go
    p = path_from_poses(np.column_stack([np.linspace(-1.0, 0.1, 50), np.zeros(50)]))
    c = controller(p)
    v, w, status, _ = c.command(np.array([0.0, 0.0, -0.3]), 0.0, 1.8)
    assert status == "rotate_to_goal_heading" and v == 0.0
    assert w == pytest.approx(min(1.8, math.sqrt(2 * 3.2 * 0.3)))  # no faster than stops in 0.3 rad


def test_circle_segment_intersection_is_on_the_circle_and_the_segment():
    rng = np.random.default_rng(0)
    for _ in range(50):
        p1 = rng.uniform(-0.3, 0.3, 2)
        p2 = p1 + rng.uniform(0.5, 1.0, 2) * rng.choice([-1, 1], 2)
        r = float(np.hypot(*p1) + 0.5 * (np.hypot(*p2) - np.hypot(*p1)))
        x, y = rpp.circle_segment_intersection(tuple(p1), tuple(p2), r)
        assert math.hypot(x, y) == pytest.approx(r, abs=1e-9)
        d = p2 - p1
        cross = d[0] * (y - p1[1]) - d[1] * (x - p1[0])
        assert abs(cross) < 1e-9 and 0 <= np.dot([x - p1[0], y - p1[1]], d) <= np.dot(d, d) + 1e-12


def test_goal_checker_is_stateful_like_nav2s():
    g = GoalChecker(GoalTolerance())
    goal = np.array([1.0, 0.0, 0.0])
    assert not g.is_goal_reached(np.array([0.7, 0.0, 0.0]), goal)
    assert not g.is_goal_reached(np.array([0.8, 0.0, 0.5]), goal)  # xy met, yaw not
    assert g.is_goal_reached(np.array([0.6, 0.0, 0.1]), goal)  # xy no longer checked


# ----------------------------------------------------------------------------- MPPI


def test_savitzky_golay_kernel_is_scipys():
    assert mppi.SAVGOL_9 == pytest.approx(savgol_coeffs(9, 2), abs=1e-7)


def nav2_savgol(seq, hist):
    """utils::savitskyGolayFilter's applyFilterOverAxis, line by line."""
    f = np.array([-21.0, 14.0, 39.0, 54.0, 59.0, 54.0, 39.0, 14.0, -21.0]) / 231.0
    n = len(seq) - 1
    out = np.array(seq, dtype=float)
    w = [hist[0], hist[1], hist[2], hist[3], seq[0], seq[1], seq[2], seq[3], seq[4]]
    for idx in range(n):
        out[idx] = float(np.dot(w, f))
        w = w[1:] + [seq[idx + 5] if idx + 5 < n else seq[n]]
    return out


def test_savitzky_golay_filter_matches_nav2s_loop():
    rng = np.random.default_rng(1)
    seq, hist = rng.normal(size=56).astype(np.float32), rng.normal(size=4).astype(np.float32)
    assert mppi.savitzky_golay(seq, hist) == pytest.approx(nav2_savgol(seq.tolist(), hist.tolist()), abs=1e-5)


def test_propagation_meets_the_acceleration_limit_and_integrates_in_closed_form():
    p = mppi.MppiParams(batch_size=3, time_steps=30)
    cvx = np.full((30, 3), 0.5, dtype=np.float32)
    cwz = np.full((30, 3), 0.8, dtype=np.float32)
    vx, wz = mppi.propagate(cvx, cwz, 0.0, 0.0, p)
    j = np.arange(30)
    assert vx[:, 0] == pytest.approx(np.minimum(0.5, 3.0 * 0.05 * j), abs=1e-6)  # ax_max dt per step
    assert wz[:, 0] == pytest.approx(np.minimum(0.8, 3.5 * 0.05 * j), abs=1e-6)
    # constant v, w: x_k = x0 + sum_{i<=k} v dt cos(yaw0 + i w dt) (the step's yaw before it)
    v, w, dt, yaw0 = 0.4, 0.7, 0.05, 0.3
    x, y, yaw = mppi.integrate(np.full((40, 1), v, np.float32), np.full((40, 1), w, np.float32),
                               np.array([1.0, -2.0, yaw0]), dt)
    k = np.arange(40)
    d = w * dt
    fac = np.sin((k + 1) * d / 2) / np.sin(d / 2)
    assert x[:, 0] == pytest.approx(1.0 + v * dt * fac * np.cos(yaw0 + k * d / 2), abs=1e-5)
    assert y[:, 0] == pytest.approx(-2.0 + v * dt * fac * np.sin(yaw0 + k * d / 2), abs=1e-5)
    assert yaw[:, 0] == pytest.approx(yaw0 + (k + 1) * d, abs=1e-5)


def test_softmax_update_is_the_direct_computation():
    rng = np.random.default_rng(2)
    costs = rng.uniform(0, 5, 200).astype(np.float32)
    cvx, cwz = rng.normal(size=(10, 200)).astype(np.float32), rng.normal(size=(10, 200)).astype(np.float32)
    w, ux, uz = mppi.softmax_update(costs, cvx, cwz, 0.3)
    c = costs.astype(float)
    e = np.array([math.exp(-(ci - c.min()) / 0.3) for ci in c])
    wd = e / e.sum()
    assert w == pytest.approx(wd, rel=1e-5, abs=1e-9)
    assert ux == pytest.approx([sum(wd[i] * cvx[t, i] for i in range(200)) for t in range(10)], abs=1e-5)
    assert uz == pytest.approx(cwz.astype(float) @ wd, abs=1e-5)


def nav2_furthest(tx, ty, px, py):
    """utils::findPathFurthestReachedPoint, line by line."""
    d = (px[None, :] - tx[:, None]) ** 2 + (py[None, :] - ty[:, None]) ** 2
    max_id = 0
    for i in range(d.shape[0]):
        best, best_j = np.inf, 0
        for j in range(max_id, d.shape[1]):
            if d[i, j] < best:
                best, best_j = d[i, j], j
        max_id = max(max_id, best_j)
    return max_id


def test_furthest_reached_point_on_a_hand_case():
    # path x = 0..9 on y = 0; trajectory ends near x = 5, then near x = 2 (the running maximum
    # restricts its search to j >= 5: index 5), then near x = 7
    px, py = np.arange(10, dtype=np.float32), np.zeros(10, dtype=np.float32)
    tx, ty = np.array([5.1, 2.0, 7.2, 6.0], np.float32), np.array([0.1, 0.0, -0.2, 0.0], np.float32)
    assert nav2_furthest(tx, ty, px, py) == 7
    assert mppi.furthest_reached(tx, ty, px, py) == 7
    assert mppi.furthest_reached(tx[:2], ty[:2], px, py) == 5


def test_furthest_reached_point_equals_nav2s_loop_on_random_cases():
    rng = np.random.default_rng(3)
    for _ in range(30):
        n, b = int(rng.integers(2, 40)), int(rng.integers(1, 60))
        px, py = rng.normal(size=n).astype(np.float32), rng.normal(size=n).astype(np.float32)
        tx, ty = rng.normal(size=b).astype(np.float32), rng.normal(size=b).astype(np.float32)
        if rng.random() < 0.3:  # ties: trajectories ending on path points
            tx[: b // 2], ty[: b // 2] = px[rng.integers(0, n, b // 2)], py[rng.integers(0, n, b // 2)]
        assert mppi.furthest_reached(tx, ty, px, py) == nav2_furthest(tx, ty, px, py)


def nav2_closest_path_pt(vec, dist, init):
    """utils::findClosestPathPt, line by line."""
    distim1 = vec[init] if init != 0 else 0.0
    for i in range(init + 1, len(vec)):
        disti = vec[i]
        if disti > dist:
            if i > 0 and dist - distim1 < disti - dist:
                return i - 1
            return i
        distim1 = disti
    return len(vec) - 1


def test_closest_path_points_equal_nav2s_sequential_search():
    rng = np.random.default_rng(4)
    vec = np.concatenate([[0.0], np.cumsum(rng.uniform(0.01, 0.1, 40))]).astype(np.float32)
    traj = np.cumsum(rng.uniform(0.0, 0.2, (13, 25)), axis=0).astype(np.float32)
    got = mppi.closest_path_points(vec, traj)
    for b in range(25):
        k = 0
        for t in range(13):
            k = nav2_closest_path_pt(vec.tolist(), float(traj[t, b]), k)
            assert got[t, b] == k


def test_mppi_follows_a_straight_path_on_the_unicycle():
    # the model itself as the plant: from 0.2 m beside the path, MPPI converges and drives
    c = mppi.Mppi(ROBOT, mppi.MppiParams(batch_size=500))
    c.set_plan(straight(0.0, length=8.0))
    pose, v, w = np.array([0.0, 0.2, 0.0]), 0.0, 0.0
    for _ in range(120):
        out = c.follow(pose, v, w)
        v, w = out.twist(ROBOT.b)
        pose = pose + np.array([v * math.cos(pose[2]), v * math.sin(pose[2]), w]) * 0.05
    # measured y 0.006 m and x 2.7 m after 6 s (seed 0)
    assert abs(pose[1]) < 0.05 and pose[0] > 2.0


def test_headline_ratio_table_on_synthetic_runs():
    from fitorobot_nav.app.nav2_table import ratio_table

    rows = []
    for seed in range(6):
        rpp_ct = 0.03 + 0.002 * seed
        rows += [{"scenario": "circle", "terrain": "gravel", "seed": str(seed), "controller": "rpp",
                  "path.mean_abs_cross_track_m": str(rpp_ct)},
                 {"scenario": "circle", "terrain": "gravel", "seed": str(seed), "controller": "mpc",
                  "path.mean_abs_cross_track_m": str(0.4 * rpp_ct)}]
    line = next(ln for ln in ratio_table(rows).splitlines() if ln.startswith("| rpp |"))
    cells = [c.strip() for c in line.split("|")]
    assert cells[2] == "0.40" and cells[3] == "<= 0.5" and cells[5] == "yes"  # MPC - 0.5 RPP < 0 on every seed


def test_mppi_tuning_coordinate_search_keeps_the_best_value_of_each_coordinate():
    """nav2_tune's search on a hand-made objective: feasible beats infeasible, then the least
    cross-track; each coordinate keeps its best value (the default if nothing beats it)."""
    from fitorobot_nav.app.experiments.nav2_tune import coordinate_search

    def ev(values):
        a, b = values.get("a", 1.0), values.get("b", 1.0)
        ct = (a - 2.0) ** 2 + (b - 1.0) ** 2 + 0.1
        return {"values": dict(values), "feasible": a < 3.0, "mean_cross_track_m": ct}

    # a = 3.0 is infeasible, a = 2.0 the least error; b = 0.5 adds 0.25
    out = coordinate_search((("a", (3.0, 2.0)), ("b", (0.5,))), ev)
    assert [r["values"] for r in out[:-1]] == [{}, {"a": 3.0}, {"a": 2.0}, {"a": 2.0, "b": 0.5}]
    assert out[-1]["best"]["values"] == {"a": 2.0}  # b = 0.5 is worse than the default 1.0
    # an infeasible candidate never replaces a feasible one, however small its error
    out = coordinate_search((("a", (5.0,)),), lambda v: {"values": dict(v), "feasible": not v,
                                                         "mean_cross_track_m": 1.0 if not v else 0.0})
    assert out[-1]["best"]["values"] == {}


def test_headline_paired_table_is_the_mean_paired_difference():
    from fitorobot_nav.app.nav2_table import paired_table

    rows = []
    for seed in range(5):
        ct = {"mpc": 0.02 + 0.001 * seed, "rpp": 0.03 + 0.001 * seed, "mppi": 0.01 + 0.003 * seed}
        rows += [{"scenario": "field", "terrain": "gravel", "seed": str(seed), "controller": c,
                  "path.mean_abs_cross_track_m": str(v)} for c, v in ct.items()]
    lines = paired_table(rows).splitlines()
    assert lines[0].split("|")[2:4] == [" rpp ", " mppi "]
    cells = [c.strip() for c in lines[2].split("|")]
    assert cells[1] == "mpc"
    assert cells[2].startswith("-0.0100 [-0.0100, -0.0100]")  # mpc - rpp = -0.01 on every seed
    assert cells[3].startswith("+0.0060")  # mpc - mppi = 0.01 - 0.002 seed: mean 0.006
