"""Reading a user's path: waypoints in YAML or CSV, or a nav_msgs/Path from a bag.

``--path FILE`` (``run``, ``launch``, a sweep's ``path`` key, a scenario's ``path``):

- ``*.yaml`` / ``*.yml``: a list of points, each ``[x, y]``, ``[x, y, speed]`` or a mapping
  ``{x: .., y: .., speed: ..}``; or a mapping with that list under ``points``;
- ``*.csv``: a header row naming the columns ``x``, ``y`` and optionally ``speed``, then
  one point per row;
- ``BAG.mcap:TOPIC``: the last nav_msgs/msg/Path on TOPIC in the bag (rosbag2 MCAP).

x, y in metres in the world frame, speed in m/s (optional: the planner's cruise speed).
Every problem is a :class:`~fitorobot_nav.params.ConfigError` (exit 2) naming the file,
the point (0-based) and the problem.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fitorobot_nav.core.path_planner import PathError, validate_points
from fitorobot_nav.params import ConfigError

COLUMNS = ("x", "y", "speed")
PATH_TYPE = "nav_msgs/msg/Path"


def _number(v: Any, where: str) -> float:
    if isinstance(v, str) and not v.strip():
        return math.nan  # an empty cell (a speed not given)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        try:
            return float(v)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: {v!r} is not a number") from None
    return float(v)


def _from_rows(rows: list[Any], where: str) -> np.ndarray:
    out = np.full((len(rows), 3), np.nan)
    for k, row in enumerate(rows):
        at = f"{where}: point {k}"
        if isinstance(row, dict):
            unknown = sorted(set(map(str, row)) - set(COLUMNS))
            if unknown:
                raise ConfigError(f"{at}: unknown column {unknown[0]!r} (allowed: {', '.join(COLUMNS)})")
            if "x" not in row or "y" not in row:
                raise ConfigError(f"{at}: needs x and y, got {sorted(row)}")
            vals = [row["x"], row["y"], row.get("speed", math.nan)]
        elif isinstance(row, (list, tuple)):
            if not 2 <= len(row) <= 3:
                raise ConfigError(f"{at}: [x, y] or [x, y, speed], got {len(row)} values")
            vals = [*row, math.nan][:3]
        else:
            raise ConfigError(f"{at}: a point is [x, y(, speed)] or {{x, y(, speed)}}, got {row!r}")
        out[k] = [_number(v, at) for v in vals]
    return out


def _yaml(path: Path) -> np.ndarray:
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ConfigError(f"path {path}: not valid YAML: {exc}") from None
    if isinstance(data, dict):
        unknown = sorted(set(map(str, data)) - {"points", "frame_id", "description"})
        if unknown:
            raise ConfigError(f"path {path}: unknown key {unknown[0]!r} (allowed: points, frame_id, description)")
        if data.get("frame_id", "world") not in ("world", "map", "odom"):
            raise ConfigError(f"path {path}: frame_id {data['frame_id']!r}: waypoints are in the world frame")
        data = data.get("points")
    if not isinstance(data, list):
        raise ConfigError(f"path {path}: expected a list of points (or 'points:'), got {type(data).__name__}")
    return _from_rows(data, f"path {path}")


def _csv(path: Path) -> np.ndarray:
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        rows = [r for r in reader if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise ConfigError(f"path {path}: empty file (a header row x,y[,speed] and the points)")
    header = [h.strip() for h in rows[0]]
    unknown = [h for h in header if h not in COLUMNS]
    if unknown:
        raise ConfigError(f"path {path}: unknown column {unknown[0]!r} (allowed: {', '.join(COLUMNS)})")
    if "x" not in header or "y" not in header:
        raise ConfigError(f"path {path}: the header must name the columns x and y, got {header}")
    points = []
    for k, r in enumerate(rows[1:]):
        if len(r) != len(header):
            raise ConfigError(f"path {path}: point {k}: {len(r)} values for the {len(header)} columns {header}")
        points.append(dict(zip(header, (v.strip() for v in r))))
    return _from_rows(points, f"path {path}")


def _bag(path: Path, topic: str) -> np.ndarray:
    from fitorobot_nav.bags.mcap_format import BagReader
    from fitorobot_nav.bags.ros2 import decode, message_class

    last = None
    seen_type = None
    try:
        for m in BagReader(path).messages():
            if m.topic != topic:
                continue
            seen_type = m.schema_name
            if m.schema_name != PATH_TYPE:
                raise ConfigError(f"path {path}:{topic}: the topic carries {m.schema_name}, not {PATH_TYPE}")
            last = m
    except ConfigError:
        raise
    except Exception as exc:  # a damaged or foreign file: the reader's own message
        raise ConfigError(f"path {path}: cannot read the bag: {exc}") from None
    if last is None:
        raise ConfigError(f"path {path}: no messages on topic {topic!r}" + ("" if seen_type else " (no such topic)"))
    cls = message_class(PATH_TYPE)
    assert cls is not None
    msg = decode(cls, last.data)
    return np.asarray([[p.pose.position.x, p.pose.position.y, math.nan] for p in msg.poses], dtype=float).reshape(-1, 3)


def split_bag_spec(spec: str) -> tuple[Path, str | None]:
    """'BAG.mcap:TOPIC' -> (BAG.mcap, TOPIC); any other file -> (file, None)."""
    head, sep, topic = spec.rpartition(":")
    if sep and head.endswith(".mcap") and topic.startswith("/"):
        return Path(head), topic
    return Path(spec), None


def load_waypoints(spec: str) -> np.ndarray:
    """The points (N, 3: x, y, speed or NaN) of a path file, checked (exit 2 on a bad one)."""
    path, topic = split_bag_spec(spec)
    if not path.is_file():
        raise ConfigError(f"path {path}: no such file")
    suffix = path.suffix.lower()
    if topic is not None:
        pts = _bag(path, topic)
    elif suffix in (".yaml", ".yml"):
        pts = _yaml(path)
    elif suffix == ".csv":
        pts = _csv(path)
    elif suffix == ".mcap":
        raise ConfigError(f"path {path}: name the topic of the nav_msgs/Path: {path}:/TOPIC")
    else:
        raise ConfigError(f"path {path}: unknown format {suffix or '(no suffix)'!r} (allowed: .yaml, .yml, .csv, .mcap:TOPIC)")
    try:
        validate_points(pts)
    except PathError as exc:
        raise ConfigError(f"path {spec}: {exc}") from None
    sp = pts[:, 2]
    bad: np.ndarray = np.flatnonzero(np.isfinite(sp) & ~((sp > 0) & (sp <= 2.0)))
    if len(bad):
        k = int(bad[0])
        raise ConfigError(f"path {spec}: point {k}: speed {sp[k]:g} m/s out of range (0, 2]")
    nonfinite = np.flatnonzero(np.isinf(sp))
    if len(nonfinite):
        raise ConfigError(f"path {spec}: point {int(nonfinite[0])}: non-finite speed")
    return pts
