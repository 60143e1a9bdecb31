"""The slip estimate on changing ground (a terrain map): its error per soil and its settling
after each transition. (The path-following figures are core.metrics.path_following_stats.)"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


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
