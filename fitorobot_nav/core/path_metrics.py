"""Path-following metrics from the true pose, and the slip estimate on changing ground.

Beside the book's time-parametrised errors (2.9), which measure how far the robot is from
where the reference robot is *now*, these measure how far it is from the *path*: the
cross-track error (the distance to the nearest point of the path followed at that time)
and the heading error to the path's tangent there.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def nearest_on_path(px: FloatArray, py: FloatArray, x: FloatArray, y: FloatArray,
                    theta: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(distance to the polyline (x, y), the path's heading at the nearest point) for points."""
    a = np.column_stack([x[:-1], y[:-1]])
    d = np.column_stack([np.diff(x), np.diff(y)])
    ll = np.maximum((d ** 2).sum(1), 1e-18)
    dist = np.empty(len(px))
    head = np.empty(len(px))
    for lo in range(0, len(px), 256):
        qx, qy = px[lo:lo + 256, None], py[lo:lo + 256, None]
        u = np.clip(((qx - a[:, 0]) * d[:, 0] + (qy - a[:, 1]) * d[:, 1]) / ll, 0.0, 1.0)
        dd = (qx - a[:, 0] - u * d[:, 0]) ** 2 + (qy - a[:, 1] - u * d[:, 1]) ** 2
        k = np.argmin(dd, axis=1)
        dist[lo:lo + 256] = np.sqrt(dd[np.arange(len(k)), k])
        uk = u[np.arange(len(k)), k]
        # the tangent: the path's own headings, interpolated along the nearest segment
        t0, t1 = theta[k], theta[k + 1]
        head[lo:lo + 256] = t0 + uk * (np.remainder(t1 - t0 + math.pi, 2 * math.pi) - math.pi)
    return dist, head


def path_following(t: FloatArray, pose: FloatArray, paths: list[tuple[float, FloatArray]],
                   until: float = math.inf) -> dict[str, Any]:
    """Cross-track and heading errors of the true poses (n, 3) at times t against the path in
    force at each time (``paths``: (from time, (m, 3) x, y, theta) in order), up to ``until``."""
    if not paths or len(t) == 0:
        return {}
    ct = np.full(len(t), np.nan)
    he = np.full(len(t), np.nan)
    starts = [p[0] for p in paths]
    which = np.searchsorted(starts, t, side="right") - 1
    for k, (_, geo) in enumerate(paths):
        m = (which == k) & (t <= until)
        if not m.any() or len(geo) < 2:
            continue
        d, h = nearest_on_path(pose[m, 0], pose[m, 1], geo[:, 0], geo[:, 1], geo[:, 2])
        ct[m] = d
        he[m] = np.abs(np.remainder(pose[m, 2] - h + math.pi, 2 * math.pi) - math.pi)
    ok = np.isfinite(ct)
    if not ok.any():
        return {}
    c, h = ct[ok], np.degrees(he[ok])
    return {"cross_track_mean_m": float(c.mean()), "cross_track_p95_m": float(np.percentile(c, 95)),
            "cross_track_max_m": float(c.max()), "heading_error_mean_deg": float(h.mean()),
            "heading_error_p95_deg": float(np.percentile(h, 95)), "heading_error_max_deg": float(h.max()),
            "samples": int(ok.sum()), "_cross_track": ct, "_heading_error_deg": np.degrees(he)}


def slip_by_soil(t: FloatArray, soil: list[list[str]], full: NDArray[np.bool_], true: FloatArray, est: FloatArray,
                 settle_pp: float = 1.0, hold_s: float = 2.0) -> dict[str, Any]:
    """The slip estimate against the true slip (n, 2 tracks) on changing ground: per soil and
    track, the mean |error| [pp] where the track is wholly on that soil; after each
    transition of a track onto a new soil, the settling time (the first time after which
    the error stays within ``settle_pp`` for ``hold_s`` or until the next transition) and the
    mean |error| once settled."""
    err = np.abs(est - true) * 100.0
    per: dict[str, dict[str, float]] = {}
    transitions: list[dict[str, Any]] = []
    settled_err: list[list[float]] = [[], []]
    for j, side in enumerate(("right", "left")):
        names = [s[j] for s in soil]
        for name in sorted(set(names)):
            m = np.asarray([n == name for n in names]) & full[:, j]
            if m.any():
                per.setdefault(name, {})[f"{side}_mean_abs_error_pp"] = float(err[m, j].mean())
                per[name][f"{side}_samples"] = int(m.sum())
        # transitions: the track wholly on a new soil after being wholly on another
        last, idx = None, []
        for k in range(len(t)):
            if not full[k, j]:
                continue
            if last is not None and names[k] != last:
                idx.append((k, last, names[k]))
            last = names[k]
        for n, (k, a, b) in enumerate(idx):
            end = idx[n + 1][0] if n + 1 < len(idx) else len(t)
            settle = None
            for i in range(k, end):
                window = (t >= t[i]) & (t <= t[i] + hold_s) & (np.arange(len(t)) < end)
                if np.all(err[window, j] <= settle_pp):
                    settle = float(t[i] - t[k])
                    settled_err[j] += err[i:end, j].tolist()
                    break
            transitions.append({"t_s": float(t[k]), "track": side, "from": a, "to": b,
                                "settling_time_s": settle})
    after = {side: (float(np.mean(settled_err[j])) if settled_err[j] else None)
             for j, side in enumerate(("right", "left"))}
    return {"per_soil": per, "transitions": transitions, "mean_abs_error_after_settling_pp": after,
            "settle_threshold_pp": settle_pp, "settle_hold_s": hold_s}
