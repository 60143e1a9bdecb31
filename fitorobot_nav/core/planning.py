"""Reference trajectories: the reference robot (2.7)-(2.8) driven by planned track speeds.

A scenario is a list of path primitives (straight segments and arcs) flown at a
nominal speed. The planner turns it into reference track speeds
(v_r^rf(t), v_l^rf(t)) with an acceleration limit at the start and the end, and
integrates the reference pose exactly (arcs of circles between grid points).
Because the whole reference is computed before the run, any future window of it
(the preview the tube MPC needs for A_v(k+i)) is available.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fitorobot_nav.core.models import unicycle_step


@dataclass(frozen=True)
class ReferenceState:
    """The reference robot at one instant (2.7)-(2.8)."""

    t: float
    x: float
    y: float
    theta: float
    v_r: float  # right track reference speed v_r^rf [m/s]
    v_l: float  # left track reference speed v_l^rf [m/s]

    def v(self) -> float:
        return 0.5 * (self.v_r + self.v_l)

    def omega(self, b: float) -> float:
        return (self.v_r - self.v_l) / b

    @property
    def pose(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta])


@dataclass(frozen=True)
class Segment:
    """One path primitive: a straight (angle_deg == 0) or an arc of ``angle_deg``.

    ``v_r``/``v_l`` are the nominal reference track speeds; for a straight they must
    be equal, for an arc their difference sets the turn rate (2.8).
    ``length_m`` is the centre-line length of a straight; an arc's length follows
    from its angle and the speeds.
    """

    v_r: float = field(metadata={"range": (0.0, 10.0), "doc": "nominal right reference track speed [m/s]"})
    v_l: float = field(metadata={"range": (0.0, 10.0), "doc": "nominal left reference track speed [m/s]"})
    length_m: float = field(default=0.0, metadata={"range": (0.0, 1.0e5), "doc": "length of a straight [m]"})
    angle_deg: float = field(default=0.0, metadata={"range": (-36000.0, 36000.0), "doc": "turn of an arc [deg] (0: a straight)"})

    def __post_init__(self) -> None:
        if self.v_r <= 0 or self.v_l < 0:
            raise ValueError(f"segment speeds must be positive (reference moves forward): {self}")
        if self.angle_deg == 0.0 and (self.length_m <= 0 or abs(self.v_r - self.v_l) > 1e-12):
            raise ValueError(f"a straight needs length_m > 0 and v_r == v_l: {self}")
        if self.angle_deg != 0.0 and abs(self.v_r - self.v_l) < 1e-12:
            raise ValueError(f"an arc needs v_r != v_l: {self}")


@dataclass(frozen=True)
class PathLimits:
    """The planner's limits for a geometric path (``planner.path``)."""

    speed_mps: float = field(default=0.5, metadata={"range": (0.01, 2.0), "doc": "cruise speed where the path gives none [m/s]"})
    accel_mps2: float = field(default=0.5, metadata={"range": (0.01, 10.0), "doc": "acceleration limit of the reference [m/s^2] (the scripted scenarios' 0.5)"})
    decel_mps2: float = field(default=0.5, metadata={"range": (0.01, 10.0), "doc": "deceleration limit of the reference [m/s^2]"})
    lateral_accel_mps2: float = field(default=0.5, metadata={"range": (0.01, 10.0), "doc": "lateral acceleration limit v^2 |kappa| [m/s^2]"})
    track_speed_max_mps: float = field(default=0.9, metadata={"range": (0.05, 2.0), "doc": "largest reference track speed v (1 + |kappa| b/2) [m/s] (robot.v_max is the track limit; the LMI and tube MPC clip a reference outside their certified boxes and count it)"})
    min_radius_m: float = field(default=1.0, metadata={"range": (0.26, 100.0), "doc": "smallest turning radius of the curve [m]: the inner track keeps (1 - b/(2R)) / (1 + b/(2R)) of the outer's speed (0.6 at 1 m), above zero as (2.1) needs (R > b/2)"})
    transition_length_m: float = field(default=1.0, metadata={"range": (0.01, 50.0), "doc": "length of each clothoid over which the curvature ramps between 0 and 1/R [m]"})
    corner_tolerance_m: float = field(default=0.5, metadata={"range": (0.0, 100.0), "doc": "a corner's fillet passes at most this far inside its waypoint (unless min_radius_m needs more) [m]"})
    ds_m: float = field(default=0.01, metadata={"range": (1e-3, 0.5), "doc": "arc-length step of the curve's samples [m]"})
    max_goal_distance_m: float = field(default=1000.0, metadata={"range": (1.0, 1.0e6), "doc": "a goal farther than this from the start is refused as unreachable [m]"})


@dataclass(frozen=True)
class Scenario:
    name: str
    segments: tuple[Segment, ...]
    accel: float = field(default=0.5, metadata={"range": (1e-3, 100.0), "doc": "acceleration limit of the reference at start/stop [m/s^2]"})
    start_pose: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0), metadata={"range": (-1.0e6, 1.0e6), "doc": "reference start pose x, y [m], theta [rad]"})
    description: str = field(default="", metadata={"doc": "free text (shown nowhere else)"})
    # a geometric path instead of segments (docs/planning.md): waypoints (x, y, speed or NaN)
    # planned with ``limits``, or a goal pose reached by a Dubins curve from start_pose
    waypoints: tuple[tuple[float, float, float], ...] = ()
    goal: tuple[float, float, float] | None = None
    limits: PathLimits = field(default_factory=PathLimits)
    path_source: str = ""  # where the waypoints came from (a file, a bag topic), for the summary
    terrain_map: str = ""  # config/terrain_maps/<name>.yaml the scenario's route is laid out on

    def __post_init__(self) -> None:
        if not self.segments and not self.waypoints and self.goal is None:
            raise ValueError(f"scenario {self.name!r} has no segments, path or goal")
        if self.accel <= 0:
            raise ValueError("accel must be > 0")


def _segment_length(seg: Segment, b: float) -> float:
    if seg.angle_deg == 0.0:
        return seg.length_m
    v = 0.5 * (seg.v_r + seg.v_l)
    omega = (seg.v_r - seg.v_l) / b
    turn_time = math.radians(abs(seg.angle_deg)) / abs(omega)
    if omega * seg.angle_deg < 0:
        raise ValueError(f"arc angle sign disagrees with v_r - v_l: {seg}")
    return v * turn_time


@dataclass(frozen=True)
class Trajectory:
    """The planned reference on a fine time grid (exact between grid points)."""

    dt: float
    t: np.ndarray  # (n,)
    pose: np.ndarray  # (n, 3) at t
    tracks: np.ndarray  # (n, 2) reference track speeds held on [t_k, t_k+1)
    b: float
    name: str = ""
    segment_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    segments: tuple[Segment, ...] = ()

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    @property
    def length_m(self) -> float:
        v = 0.5 * (self.tracks[:-1, 0] + self.tracks[:-1, 1])
        return float(np.sum(np.abs(v)) * self.dt)

    def state(self, t: float) -> ReferenceState:
        """The reference robot at time t (held at the final pose after the end)."""
        if t <= 0.0:
            k, rem = 0, 0.0
        elif t >= self.t[-1]:
            p = self.pose[-1]
            return ReferenceState(t=t, x=float(p[0]), y=float(p[1]), theta=float(p[2]), v_r=0.0, v_l=0.0)
        else:
            k = min(int(t / self.dt), len(self.t) - 2)
            rem = t - float(self.t[k])
        vr, vl = float(self.tracks[k, 0]), float(self.tracks[k, 1])
        p = self.pose[k]
        if rem > 0.0:
            p = unicycle_step(p, 0.5 * (vr + vl), (vr - vl) / self.b, rem)
        return ReferenceState(t=t, x=float(p[0]), y=float(p[1]), theta=float(p[2]), v_r=vr, v_l=vl)

    def preview(self, t0: float, n: int, dt: float) -> list[ReferenceState]:
        """The reference at t0 + k dt for k = 1..n (known ahead: the planner's preview)."""
        return [self.state(t0 + k * dt) for k in range(1, n + 1)]

    def track_speed_range(self, cruise_only: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Min and max of (v_r^rf, v_l^rf) over the plan (optionally excluding the ramps)."""
        tr = self.tracks[:-1]
        if cruise_only:
            tr = tr[self._cruise_mask()]
        return tr.min(axis=0), tr.max(axis=0)

    def _cruise_mask(self) -> np.ndarray:
        """Grid cells where the reference runs at its segment's nominal speed (no ramp)."""
        ramp = np.zeros(len(self.t) - 1, dtype=bool)
        v = 0.5 * (self.tracks[:-1, 0] + self.tracks[:-1, 1])
        # ramps are where the speed is below what it reaches within the segment
        seg = self.segment_index[:-1] if len(self.segment_index) else np.zeros(len(v), dtype=int)
        for s in np.unique(seg):
            m = seg == s
            ramp[m] = v[m] < 0.999 * v[m].max()
        return ~ramp


def plan(scenario: Scenario, b: float, dt: float = 0.01) -> Trajectory:
    """Time-parametrise a scenario with the acceleration limit and integrate (2.7) (a
    scenario with a path or a goal: core.path_planner.plan_trajectory).

    Speeds of each segment are scaled by one factor s(t) <= 1 (keeping the
    curvature), s = min(1, a t / v_0, sqrt(2 a d_left) / v) so the reference starts
    and stops at rest.
    """
    if scenario.waypoints or scenario.goal is not None:
        # the path planner sits above this module (it builds on Trajectory and PathLimits):
        # core.path_planner.plan_trajectory takes every kind of scenario
        raise ValueError(f"scenario {scenario.name!r} is a path or a goal: plan it with "
                         "core.path_planner.plan_trajectory (or plan_scenario)")
    segs = scenario.segments
    lengths = [_segment_length(s, b) for s in segs]
    ts, poses, tracks, seg_idx = _integrate(scenario, lengths, b, dt)
    tracks.append((0.0, 0.0))
    seg_idx.append(len(segs) - 1)
    t_arr = np.asarray(ts)
    # the grid must be uniform for Trajectory.state's index arithmetic; the very last
    # cell may be shorter (the plan's end), which state() handles by holding the end.
    return Trajectory(
        dt=dt,
        t=t_arr,
        pose=np.asarray(poses),
        tracks=np.asarray(tracks),
        b=b,
        name=scenario.name,
        segment_index=np.asarray(seg_idx, dtype=int),
        segments=tuple(segs),
    )


def _integrate(scenario: Scenario, lengths: list[float], b: float, dt: float
               ) -> tuple[list[float], list[np.ndarray], list[tuple[float, float]], list[int]]:
    """The plan's grid: times, poses, the track speeds held over each cell and its segment."""
    segs = scenario.segments
    total = float(sum(lengths))
    v0 = 0.5 * (segs[0].v_r + segs[0].v_l)
    a = scenario.accel
    ts: list[float] = [0.0]
    poses: list[np.ndarray] = [np.asarray(scenario.start_pose, dtype=float)]
    tracks: list[tuple[float, float]] = []
    seg_idx: list[int] = []
    k_seg, d_in_seg, d_done, t = 0, 0.0, 0.0, 0.0
    max_steps = int(1e7)
    v_stop = 1e-3  # the last cell's speed floor, so the plan reaches its end
    for _ in range(max_steps):
        if k_seg >= len(segs):
            break
        seg = segs[k_seg]
        v_nom = 0.5 * (seg.v_r + seg.v_l)
        d_left = total - d_done
        s = min(1.0, a * (t + 0.5 * dt) / v0, math.sqrt(2.0 * a * max(d_left, 0.0)) / v_nom)
        s = max(s, v_stop / v_nom)
        p, (vr, vl), k_seg, d_in_seg, d_inc, step = _cell(segs, lengths, b, dt, k_seg, d_in_seg, poses[-1], s)
        d_done += d_inc
        tracks.append((vr, vl))
        seg_idx.append(min(k_seg, len(segs) - 1))
        t += step
        ts.append(t)
        poses.append(p)
    return ts, poses, tracks, seg_idx


def _cell(segs: tuple[Segment, ...], lengths: list[float], b: float, dt: float, k_seg: int, d_in_seg: float,
          pose: np.ndarray, s: float) -> tuple[np.ndarray, tuple[float, float], int, float, float, float]:
    """One grid cell at speed factor s from segment k_seg (d_in_seg into it): the pose at its end,
    the track speeds recorded for it, the segment and distance into it after, the distance
    travelled and the cell's length in time."""
    seg = segs[k_seg]
    v_nom = 0.5 * (seg.v_r + seg.v_l)
    vr, vl = s * seg.v_r, s * seg.v_l
    v = s * v_nom
    step = dt
    seg_left = lengths[k_seg] - d_in_seg
    advance_seg = False
    if v * dt >= seg_left:
        step = seg_left / v
        advance_seg = True
    p = unicycle_step(pose, v, (vr - vl) / b, step)
    # cells are uniform in time: a segment boundary inside a cell is resolved by
    # finishing the cell on the next segment at the same speed factor.
    if advance_seg and k_seg + 1 < len(segs) and step < dt:
        nxt = segs[k_seg + 1]
        rest = dt - step
        vr2, vl2 = s * nxt.v_r, s * nxt.v_l
        p = unicycle_step(p, 0.5 * (vr2 + vl2), (vr2 - vl2) / b, rest)
        # record the cell with the speeds of the segment it spends most time in;
        # the pose at the grid point stays exact.
        if rest > step:
            vr, vl = vr2, vl2
        return p, (vr, vl), k_seg + 1, 0.5 * (vr2 + vl2) * rest, seg_left + 0.5 * (vr2 + vl2) * rest, dt
    if advance_seg:
        return p, (vr, vl), k_seg + 1, 0.0, seg_left, step
    return p, (vr, vl), k_seg, d_in_seg + v * dt, v * dt, step


def scenario_from_mapping(name: str, data: dict[str, Any]) -> Scenario:
    """Build a scenario from its YAML form (config/scenarios/NAME.yaml), validating every
    key like a parameter file (types, finite values, ranges; ConfigError names the key)."""
    from fitorobot_nav.params import ConfigError, from_mapping

    where = f"scenario {name}"
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: the file must hold a mapping (segments, accel, start_pose, description)")
    if "waypoints" in data or "goal" in data:
        return _path_scenario(name, data, where)
    raw = data.get("segments")
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{where}: 'segments' must be a non-empty list of segments, got {raw!r}")
    segs = tuple(from_mapping(Segment, s, where=f"{where}: segments[{k}]") for k, s in enumerate(raw))
    rest = {k: v for k, v in data.items() if k != "segments"}
    if "name" in rest:
        raise ConfigError(f"{where}: unknown key 'name' (the scenario's name is its file name)")
    return from_mapping(Scenario, {**rest, "name": name, "segments": segs}, where=where)


def _path_scenario(name: str, data: dict[str, Any], where: str) -> Scenario:
    """A scenario with waypoints (x, y, speed or NaN; the caller has read its ``path``
    file) or a ``goal`` [x, y, yaw_deg]; the robot starts at the path's first point with
    its first leg's heading unless ``start_pose`` is given."""
    from fitorobot_nav.params import ConfigError, from_mapping

    rest = {k: v for k, v in data.items() if k not in ("waypoints", "goal", "terrain_map", "path_source", "segments")}
    if "segments" in data:
        raise ConfigError(f"{where}: give segments or a path/goal, not both")
    if "name" in rest:
        raise ConfigError(f"{where}: unknown key 'name' (the scenario's name is its file name)")
    base = from_mapping(Scenario, {**rest, "name": name, "segments": (Segment(0.5, 0.5, 1.0),)}, where=where)
    wp = tuple((float(p[0]), float(p[1]), float(p[2])) for p in data.get("waypoints") or ())
    goal = None
    if data.get("goal") is not None:
        g = data["goal"]
        if not isinstance(g, (list, tuple)) or len(g) != 3:
            raise ConfigError(f"{where}: goal must be [x_m, y_m, yaw_deg], got {g!r}")
        goal = (float(g[0]), float(g[1]), math.radians(float(g[2])))
    start = base.start_pose
    if wp and "start_pose" not in data:
        start = (wp[0][0], wp[0][1], math.atan2(wp[1][1] - wp[0][1], wp[1][0] - wp[0][0]))
    return Scenario(name=name, segments=(), accel=base.accel, start_pose=start, description=base.description,
                    waypoints=wp, goal=goal, path_source=str(data.get("path_source", "")),
                    terrain_map=str(data.get("terrain_map", "")))
