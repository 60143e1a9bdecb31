"""The fused filter's covariance split by the noise that put it there (issue 26).

    python3 tools/covariance_budget.py OUT [RUN OPTIONS ...]     # one run, then its budget
    python3 tools/covariance_budget.py --report OUT [OUT ...]   # the table again (several runs: their mean)

Runs ``fitorobot-nav run --quiet [RUN OPTIONS] --out OUT/run`` in this process with the fused
filter's covariance P carried as a sum of parts, each propagated with the filter's own Jacobians,
gains and clones (the Joseph update is linear in P for a given gain, so the parts add up to P to
rounding; the script prints the largest difference): the prior, by state group (``P0_*``); each
process-noise term of the prediction (``Q_*``: the position and heading walks, the encoders'
reading noise, the slips' walk and turn-change noise, v_y, the camera scale's, gyro bias's and
compass scale's walks, the radar's multipath); each measurement's R (``R_<kind>``, the VO's
adaptive factor included); the compass keyframe error's resets (``b_k_reset``); the slip
model's relaxation and the gate's resets. For every /odom sample of the run it prints each part's
share of the position variance (trace of the xy block) and of the heading variance, and the
ANEES the run would have without that part (the same errors against P less the part: how much
of the covariance the part explains). The errors come from the ground-truth oracle in
``trajectory.csv`` (the evaluation's; the filter never reads it). Writes OUT/budget.json.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from fitorobot_nav.core.estimation import fused as FU
from fitorobot_nav.core.estimation import kalman as KA
from fitorobot_nav.core.estimation.fused_sensors import BETA, BK, EPS, IL, IR, KAP, MP, TH, THC, THK, VY, XC, YC, X, Y

_init, _predict, _close = FU.FusedFilter.__init__, FU.FusedFilter._predict, FU.FusedFilter.close_window
_GROUPS = {"P0_pose": [X, Y, TH, XC, YC, THC, THK], "P0_slips": [IR, IL], "P0_vy": [VY], "P0_eps": [EPS],
           "P0_gyro_bias": [BETA], "P0_compass_scale": [KAP], "P0_radar_mp": [MP], "P0_bk": [BK]}


def _add(parts: dict[str, np.ndarray], key: str, m: np.ndarray) -> None:
    parts[key] = parts[key] + m if key in parts else m.copy()


def _diag(n: int, entries: dict[int, float]) -> np.ndarray:
    m = np.zeros((n, n))
    for i, v in entries.items():
        m[i, i] = v
    return m


def _instrument(ff: Any, records: list[list[dict[str, Any]]]) -> None:
    kf = ff.kf
    n = kf.P.shape[0]
    parts: dict[str, np.ndarray] = {}
    for g, idx in _GROUPS.items():
        m = np.zeros((n, n))
        m[np.ix_(idx, idx)] = kf.P[np.ix_(idx, idx)]
        parts[g] = m
    ff._budget, ff._kind = parts, "?"
    records.append([])
    ff._records = records[-1]
    predict_rows, update, relax, clone, reset_block, measure = (
        kf.predict_rows, kf.update, kf.relax, kf.clone, kf.reset_block, kf.measure)

    def predict_rows_(x_new: Any, rows: Any, F_rows: Any, Q: Any) -> None:
        r = list(rows)
        for key, P in parts.items():
            A = P.copy()
            A[r, :] = F_rows @ P
            P2 = A.copy()
            P2[:, r] = A @ F_rows.T
            parts[key] = P2
        dt, qe, b2 = ff._budget_dt, ff._budget_qe, ff.b * ff.b
        slip_walk = np.zeros((n, n))
        slip_walk[IR:IL + 1, IR:IL + 1] = ff._q_slip * dt
        turn = np.zeros((n, n))
        turn[IR:IL + 1, IR:IL + 1] = Q[IR:IL + 1, IR:IL + 1] - ff._q_slip * dt
        for key, m in (("Q_encoder_reading", _diag(n, {X: 0.5 * qe, Y: 0.5 * qe, TH: 2 * qe / b2})),
                       ("Q_position_walk", _diag(n, {X: Q[X, X] - 0.5 * qe, Y: Q[Y, Y] - 0.5 * qe})),
                       ("Q_heading_walk", _diag(n, {TH: Q[TH, TH] - 2 * qe / b2})),
                       ("Q_slip_walk", slip_walk), ("Q_turn_change", turn), ("Q_vy", _diag(n, {VY: Q[VY, VY]})),
                       ("Q_eps_walk", _diag(n, {EPS: Q[EPS, EPS]})), ("Q_gyro_bias_walk", _diag(n, {BETA: Q[BETA, BETA]})),
                       ("Q_compass_scale_walk", _diag(n, {KAP: Q[KAP, KAP]})), ("Q_radar_mp", _diag(n, {MP: Q[MP, MP]}))):
            _add(parts, key, m)
        predict_rows(x_new, rows, F_rows, Q)

    def measure_(m: Any, **kw: Any) -> Any:
        ff._kind = m.kind
        return measure(m, **kw)

    def update_(nu: Any, S: Any, H: Any, R: Any, frozen: Any = ()) -> None:
        K = np.linalg.solve(S, H @ kf.P).T  # the gain the update will use (Schmidt rows zeroed)
        if frozen:
            K[list(frozen), :] = 0.0
        A = np.eye(n) - K @ H
        for key in parts:
            parts[key] = A @ parts[key] @ A.T
        _add(parts, "R_" + ff._kind, K @ R @ K.T)
        update(nu, S, H, R, frozen)

    def relax_(states: Any, target: Any, decay: Any, variance: Any) -> None:
        i = list(states)
        D = np.eye(n)
        D[np.ix_(i, i)] = KA._T_INV @ np.diag(decay) @ KA._T
        for key in parts:
            parts[key] = D @ parts[key] @ D.T
        q = np.zeros((n, n))
        q[np.ix_(i, i)] = KA._T_INV @ np.diag((1.0 - np.asarray(decay) ** 2) * np.asarray(variance)) @ KA._T_INV.T
        _add(parts, "slip_model", q)
        relax(states, target, decay, variance)

    def clone_(dst: Any, src: Any) -> None:
        for P in parts.values():
            P[list(dst), :] = P[list(src), :]
            P[:, list(dst)] = P[:, list(src)]
        clone(dst, src)

    def reset_block_(states: Any, variance: float) -> None:
        i = list(states)
        for P in parts.values():
            P[i, :] = 0.0
            P[:, i] = 0.0
        _add(parts, "b_k_reset" if i == [BK] else "gate_reset", _diag(n, {k: variance for k in i}))
        reset_block(states, variance)

    def reset_(*a: Any) -> None:
        # the gate's recovery: WindowKalman's map (the old slips' error in the window's motion
        # replaced by the new slips'), or GatedKalman's reset_block (wrapped above)
        J = getattr(kf, "slip_jacobian", None)
        if J is None:
            reset(*a)
            return
        s, p = list(kf.gate.reset_states), [X, Y, TH]
        A = np.eye(n)
        A[np.ix_(p, s)] = -J
        A[np.ix_(s, s)] = 0.0
        B = np.zeros((n, len(s)))
        B[p, :] = J
        B[s, :] = np.eye(len(s))
        for key in parts:
            parts[key] = A @ parts[key] @ A.T
        _add(parts, "gate_reset", kf.gate.reset_variance * (B @ B.T))
        reset(*a)

    reset = kf.reset
    kf.predict_rows, kf.update, kf.relax, kf.clone, kf.reset_block, kf.measure, kf.reset = (
        predict_rows_, update_, relax_, clone_, reset_block_, measure_, reset_)


def _predict_(self: Any, dphi: Any, dt: float, angle_noise_rad: float) -> None:
    self._budget_dt, self._budget_qe = dt, 2.0 * (self.rho * angle_noise_rad) ** 2
    _predict(self, dphi, dt, angle_noise_rad)


def _close_(self: Any, t: float, camera: Any = None) -> Any:
    u = _close(self, t, camera)
    err = float(np.max(np.abs(sum(self._budget.values()) - self.kf.P)))
    self._records.append({"t": float(t), "err": err, "P": self.kf.P[:3, :3].tolist(),
                          "parts": {k: v[:3, :3].tolist() for k, v in self._budget.items()}})
    return u


def report(outs: list[str]) -> None:
    means: dict[str, list[list[float]]] = defaultdict(lambda: [[], [], [], []])
    for out in outs:
        rec = json.loads((Path(out) / "budget.json").read_text())[0]
        t = np.genfromtxt(Path(out) / "run" / "trajectory.csv", delimiter=",", names=True)
        rt = np.array([r["t"] for r in rec])
        keys = sorted({k for r in rec for k in r["parts"]})
        acc: dict[str, list[list[float]]] = {k: [[], [], [], []] for k in keys}
        base_p, base_h = [], []
        for row in t:
            i = int(np.searchsorted(rt, row["t"], side="right")) - 1
            if i < 0 or not np.isfinite(row["x_est"]):
                continue
            r = rec[i]
            P = np.array(r["P"])
            e = np.array([row["x_true"] - row["x_est"], row["y_true"] - row["y_est"]])
            eh = (row["th_true"] - row["th_est"] + np.pi) % (2 * np.pi) - np.pi
            base_p.append(float(e @ np.linalg.solve(P[:2, :2], e)))
            base_h.append(eh * eh / P[2, 2])
            for k in keys:
                Pj = np.array(r["parts"].get(k, np.zeros((3, 3))))
                rest = P[:2, :2] - Pj[:2, :2]
                a = acc[k]
                a[0].append(np.trace(Pj[:2, :2]) / np.trace(P[:2, :2]))
                a[1].append(Pj[2, 2] / P[2, 2])
                a[2].append(float(e @ np.linalg.solve(rest, e)) if np.linalg.eigvalsh(rest).min() > 1e-14 else np.nan)
                a[3].append(eh * eh / (P[2, 2] - Pj[2, 2]) if P[2, 2] - Pj[2, 2] > 1e-16 else np.nan)
        print(f"== {out}: ANEES position {np.mean(base_p):.2f}, heading {np.mean(base_h):.2f} ({len(base_p)} samples; "
              f"parts sum to P within {max(r['err'] for r in rec):.1e})")
        print(f"{'part':22s} {'pos. share %':>12s} {'head. share %':>13s} {'ANEES pos. without':>18s} {'ANEES head. without':>19s}")
        for k in keys:
            row_ = [100 * np.mean(acc[k][0]), 100 * np.mean(acc[k][1]), np.nanmean(acc[k][2]), np.nanmean(acc[k][3])]
            for j, v in enumerate(row_):
                means[k][j].append(v)
            if row_[0] >= 0.5 or row_[1] >= 0.5:
                print(f"{k:22s} {row_[0]:12.1f} {row_[1]:13.1f} {row_[2]:18.2f} {row_[3]:19.2f}")
    if len(outs) > 1:
        print(f"== the mean of the {len(outs)} runs")
        for k, v in sorted(means.items(), key=lambda kv: -float(np.mean(kv[1][0]) + np.mean(kv[1][1]))):
            m = [float(np.mean(x)) for x in v]
            if m[0] >= 0.5 or m[1] >= 0.5:
                print(f"{k:22s} {m[0]:12.1f} {m[1]:13.1f} {m[2]:18.2f} {m[3]:19.2f}")


def main(argv: list[str]) -> int:
    if argv and argv[0] == "--report":
        report(argv[1:])
        return 0
    if not argv:
        print(__doc__)
        return 2
    out = Path(argv[0])
    records: list[list[dict[str, Any]]] = []  # one list per fused filter the run builds

    def _init_(self: Any, *a: Any, **k: Any) -> None:
        _init(self, *a, **k)
        _instrument(self, records)

    FU.FusedFilter.__init__ = _init_  # type: ignore[method-assign]
    FU.FusedFilter._predict = _predict_  # type: ignore[method-assign]
    FU.FusedFilter.close_window = _close_  # type: ignore[method-assign]
    from fitorobot_nav.app.cli import command
    sys.argv = ["fitorobot-nav", "run", "--quiet", *argv[1:], "--out", str(out / "run")]
    rc = command()
    (out / "budget.json").write_text(json.dumps(records))
    report([str(out)])
    return int(rc or 0)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
