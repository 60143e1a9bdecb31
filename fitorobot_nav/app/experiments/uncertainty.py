"""`experiment uncertainty`: identify the additive uncertainty W of (2.28) (Section 2.7.3).

Two sources of one-step residuals w(k) = e(k+1) - A_v(k) e(k) - B_d u(k):

1. **simulated runs** of the configured plant (circle and U-shape, gravel and sand, the
   FL controller so that W does not depend on an MPC designed with it): e(k) sampled
   every Ts from the evaluation table, u(k) the virtual input (2.13)-(2.14) of the
   commanded track speeds with the controller's slip estimate, A_v(k) of (2.29) with
   the MPC's nominal slip and the interval's mean reference (as the MPC predicts). With ground-truth localisation this is the plant/model
   mismatch (actuator lag, slip variation and estimate noise, lateral skid when the
   plant has it); with VO+VC localisation the controller's error also carries the
   localisation error; the difference is the localisation enlargement.
2. **the book's sampling** (Table 2.2): 1000 random points e in E, v^rf in [0.1, 1.4],
   slips in [5, 25] %, through the exact error dynamics (2.10) (RK4) against the linear
   model (2.26), at the book's Ts = 0.1 s and at ours, with track speeds drawn (a) as the
   book's table says, uniformly in [-2, 2] m/s, and (b) near the reference,
   v_j = v_j^rf / (1 - i_j) + N(0, 0.05) m/s (what a tracking controller commands).

For the configuration (issue 15), ``controller_view`` takes the residuals of the error the
controller sees with the default localisation (VO+VC) and the given ``--slip-source``, which
carry the localisation error as the book's W does (Section 2.7.3), and tries four symmetric
boxes in the tube design (configured E, U, N): a bound (1.2 x max |w|), the max, and the 99th
and 95th percentiles; the first feasible one is ``selected`` (a percentile is not a bound:
the run's certificate counts the steps outside it). When the bound fails, the largest feasible
fraction of it and the E it would need are reported.

The ground-truth W below is a symmetric box: the largest |w| of the ground-truth runs times a margin
(it holds the plant/model mismatch and the slip-estimate noise: the runs use the
plant's noisy slip reading). The localisation enlargement (largest |w_vo - w_gt| of
the VO+VC runs) is reported, with whether the tube design is still feasible with it.
``--bag PATH`` identifies W from a recorded run instead (MCAP, ``run --record``): the
controller's own error, commands, reference and slip estimate from its topics.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from fitorobot_nav.core.control.tube_design import (
    MpcParams,
    TubeDesignError,
    b_matrix,
    design_tube_mpc,
)
from fitorobot_nav.core.models import (
    RobotParams,
    discrete_error_matrices,
    error_step_exact,
    nominal_error_matrix,
    tracking_error,
    virtual_inputs,
)

SCENARIOS = ("circle", "u-shape")
TERRAINS = ("gravel", "sand")
MARGIN = 1.2  # safety factor on the identified bounds


def residuals_from_table(table: dict[str, np.ndarray], ts: float, b: float, nominal_slip: tuple[float, float],
                         use_estimate: bool = False) -> np.ndarray:
    """(K, 3) one-step residuals of (2.28) from an evaluation table (columns of evaluation_node)."""
    t = table["t"]
    if use_estimate:
        e_all = np.array([tracking_error((xr, yr, tr), (xe, ye, te)) for xr, yr, tr, xe, ye, te in
                          zip(table["x_ref"], table["y_ref"], table["th_ref"], table["x_est"], table["y_est"], table["th_est"])])
    else:
        e_all = np.stack([table["e_x"], table["e_y"], table["e_th"]], axis=1)
    dt = float(np.median(np.diff(t)))
    step = max(1, int(round(ts / dt)))
    idx = np.arange(int(round(ts / dt)), len(t) - step - 1, step)
    bd = b_matrix(ts)
    out = []
    for j in idx:
        j_cmd = j + 1  # the command issued at t_k is recorded on the next row
        # the interval's mean reference, as the MPC's model uses it (the midpoint of the plan)
        vref = (float(np.mean(table["v_r_ref"][j:j + step])), float(np.mean(table["v_l_ref"][j:j + step])))
        if min(vref) <= 0.05:  # standing start / end: A_v is outside any useful polytope
            continue
        slip = (table["slip_r_est"][j], table["slip_l_est"][j])
        u = virtual_inputs((table["v_r_cmd"][j_cmd], table["v_l_cmd"][j_cmd]), (*vref, *slip), b)
        a_v = nominal_error_matrix(vref, nominal_slip, ts, b)
        w = e_all[j + step] - a_v @ e_all[j] - bd @ u
        if np.all(np.isfinite(w)):
            out.append(w)
    return np.array(out).reshape(-1, 3)


def residuals_from_bag(path: Path | str, ts: float, b: float, nominal_slip: tuple[float, float]
                       ) -> tuple[np.ndarray, dict[str, Any]]:
    """(K, 3) residuals of (2.28) from a recorded run (MCAP, issue 9): the controller's own
    error and commands from /controller/diagnostics, the reference from /reference (mean over
    the period), the slip estimate from /slip. Works on any robot that publishes these."""
    from fitorobot_nav.app.replay import read_all
    from fitorobot_nav.bags import ros2

    msgs, report = read_all(path)
    diag, ref, slip = [], [], []
    for m in msgs:
        if m.topic not in ("/controller/diagnostics", "/reference", "/slip"):
            continue
        cls = ros2.message_class(m.schema_name)
        if cls is None:
            continue
        msg = ros2.decode(cls, m.data)
        stamp = ros2.header_stamp_ns(msg)
        t = (stamp if stamp is not None else m.log_time_ns) * 1e-9
        if m.topic == "/controller/diagnostics":
            if msg.status != "inputs_stale":
                diag.append((t, msg.e_x, msg.e_y, msg.e_theta, msg.v_r_cmd, msg.v_l_cmd))
        elif m.topic == "/reference":
            v, w = msg.twist.twist.linear.x, msg.twist.twist.angular.z
            ref.append((t, v + 0.5 * b * w, v - 0.5 * b * w))
        else:
            slip.append((t, msg.slip_right, msg.slip_left))
    info = {"bag": str(path), "controller_steps": len(diag), "damaged": bool(report.damaged),
            "report": report.describe()}
    if len(diag) < 2 or not ref:
        return np.zeros((0, 3)), info
    d, r_ = np.array(diag), np.array(ref)
    s_ = np.array(slip) if slip else np.zeros((1, 3))
    bd = b_matrix(ts)
    out = []
    for k in range(len(d) - 1):
        t0, t1 = d[k, 0], d[k + 1, 0]
        if abs((t1 - t0) - ts) > 0.25 * ts:
            continue
        sel = (r_[:, 0] >= t0) & (r_[:, 0] < t1)
        if not np.any(sel):
            continue
        vref = (float(np.mean(r_[sel, 1])), float(np.mean(r_[sel, 2])))
        if min(vref) <= 0.05:
            continue
        j = int(np.searchsorted(s_[:, 0], t0, side="right")) - 1
        sl = (float(s_[j, 1]), float(s_[j, 2])) if j >= 0 and slip else (0.0, 0.0)
        u = virtual_inputs((d[k, 4], d[k, 5]), (*vref, *sl), b)
        w = d[k + 1, 1:4] - nominal_error_matrix(vref, nominal_slip, ts, b) @ d[k, 1:4] - bd @ u
        if np.all(np.isfinite(w)):
            out.append(w)
    return np.array(out).reshape(-1, 3), info


def book_sampling(rng: np.random.Generator, ts: float, robot: RobotParams, n: int = 1000,
                  near_reference: bool = False) -> dict[str, np.ndarray]:
    """Table 2.2 sampling through (2.10) vs (2.26); returns samples and residuals."""
    e = rng.uniform(-1, 1, (n, 3)) * np.array([0.5, 0.5, math.radians(20)])
    vref = rng.uniform(0.1, 1.4, (n, 2))
    slip = rng.uniform(0.05, 0.25, (n, 2))
    if near_reference:
        tracks = vref / (1 - slip) + rng.normal(0, 0.05, (n, 2))
    else:
        tracks = rng.uniform(-2, 2, (n, 2))
    w = np.empty((n, 3))
    for k in range(n):
        g = (*vref[k], *slip[k])
        a, bd = discrete_error_matrices(g, ts, robot.b)
        u = virtual_inputs(tracks[k], g, robot.b)
        w[k] = error_step_exact(e[k], tracks[k], vref[k], slip[k], ts, robot) - (a @ e[k] + bd @ u)
    return {"e": e, "v_ref": vref, "slip": slip, "tracks": tracks, "w": w}


def _bounds(w: np.ndarray) -> dict[str, list[float]]:
    if w.size == 0:
        return {"min": [0.0] * 3, "max": [0.0] * 3, "p99_abs": [0.0] * 3}
    return {"min": w.min(axis=0).tolist(), "max": w.max(axis=0).tolist(),
            "p99_abs": np.percentile(np.abs(w), 99, axis=0).tolist(), "n": int(w.shape[0])}


def _fmt(bd: dict[str, Any]) -> str:
    lo, hi = bd["min"], bd["max"]
    return (f"[{lo[0]:+.4f}, {hi[0]:+.4f}] | [{lo[1]:+.4f}, {hi[1]:+.4f}] | "
            f"[{math.degrees(lo[2]):+.3f}, {math.degrees(hi[2]):+.3f}]")


def bag_main(bag: Path, out_dir: Path, ts: float, b: float, mpc: MpcParams) -> int:
    """W from a recorded run: the controller's own error (its localisation included)."""
    if not bag.is_file():
        raise FileNotFoundError(f"--bag {bag}: no such file")
    w, info = residuals_from_bag(bag, ts, b, mpc.nominal_slip)
    if w.shape[0] == 0:
        raise FileNotFoundError(f"--bag {bag}: no consecutive controller steps with a moving reference "
                                "(needs /controller/diagnostics, /reference and /slip)")
    bounds = _bounds(w)
    chosen = MARGIN * np.max(np.abs(w), axis=0)
    res = {"source": info, "Ts": ts, "residuals": bounds,
           "chosen_W_half_widths": {"w_x_m": float(chosen[0]), "w_y_m": float(chosen[1]),
                                    "w_theta_deg": float(math.degrees(chosen[2]))}}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(json.dumps(res, indent=1) + "\n")
    md = "\n".join(["# Additive uncertainty W from a recorded bag", "", f"Bag {bag} ({info['report']}); Ts = {ts} s.", "",
                    "| source | w_x [m] | w_y [m] | w_theta [deg] | samples |", "|---|---|---|---|---|",
                    f"| {bag.name} (controller's error) | {_fmt(bounds)} | {bounds.get('n', 0)} |", "",
                    f"Chosen W ({MARGIN} x max |w|): |w_x| <= {chosen[0]:.4f} m, |w_y| <= {chosen[1]:.4f} m, "
                    f"|w_theta| <= {math.degrees(chosen[2]):.3f} deg."]) + "\n"
    (out_dir / "results.md").write_text(md)
    print(md)  # the command prints the final folder (out_dir is its temporary copy)
    return 0


def _feasible(mpc: MpcParams, robot: RobotParams, w: np.ndarray, e_scale: float = 1.0) -> tuple[bool, str]:
    prm = dataclasses.replace(mpc, w_max=(float(w[0]), float(w[1]), float(math.degrees(w[2]))),
                              e_max=(mpc.e_max[0] * e_scale, mpc.e_max[1] * e_scale),
                              e_theta_max_deg=mpc.e_theta_max_deg * e_scale)
    try:
        design_tube_mpc(prm, robot)
        return True, "ok"
    except TubeDesignError as exc:
        return False, str(exc.report.get("status", "failed"))


def _bisect(ok: Any, lo: float, hi: float, tol: float = 0.01) -> float:
    """Largest x in [lo, hi] with ok(x) (ok monotone decreasing), or the smallest with ok(x) when
    ``lo > hi`` (then it searches downwards from lo)."""
    a, b = lo, hi
    while abs(b - a) > tol:
        mid = 0.5 * (a + b)
        a, b = (mid, b) if ok(mid) else (a, mid)
    return a


def w_candidates(w: np.ndarray) -> dict[str, np.ndarray]:
    """Symmetric boxes from one-step residuals: a bound (MARGIN x max |w|), the max, and the
    99th / 95th percentiles of |w| per component (not bounds: a fraction of steps leaves them)."""
    a = np.abs(w)
    return {f"bound_{MARGIN:g}x_max": MARGIN * a.max(axis=0), "max": a.max(axis=0),
            "p99": np.percentile(a, 99, axis=0), "p95": np.percentile(a, 95, axis=0)}


def _simulate(cfg: Any, controller: str, seed: int, quiet: bool, mpc: MpcParams, slip_source: str
              ) -> tuple[list[dict[str, Any]], list[np.ndarray], list[np.ndarray], list[np.ndarray], str]:
    """The runs: every scenario x terrain, with ground truth and with the default localisation;
    the residuals w: of the true error, of the localisation part, and of the error the controller
    sees (its pose estimate: localisation error included, as the book's W (2.7.3))."""
    from tqdm import tqdm

    from fitorobot_nav.app.launch import RunOptions, run

    ts, b = cfg.controller.period_s, cfg.robot.b
    runs: list[dict[str, Any]] = []
    w_gt_all, w_loc_all, w_ctrl_all = [], [], []
    default_loc = RunOptions().resolved(cfg).localization  # the default run's localisation (the configuration's)
    jobs = [(sc, te, loc) for sc in SCENARIOS for te in TERRAINS for loc in ("ground-truth", default_loc)]
    for sc, te, loc in tqdm(jobs, desc="uncertainty", disable=quiet or None):
        r = run(RunOptions(scenario=sc, controller=controller, terrain=te, seed=seed, localization=loc,
                           slip_source=slip_source), cfg=cfg)
        w_true = residuals_from_table(r.table, ts, b, mpc.nominal_slip)
        entry: dict[str, Any] = {"scenario": sc, "terrain": te, "localization": loc, "true_error": _bounds(w_true)}
        if loc == "ground-truth":
            w_gt_all.append(w_true)
        else:
            w_est = residuals_from_table(r.table, ts, b, mpc.nominal_slip, use_estimate=True)
            w_ctrl_all.append(w_est)
            entry["estimated_error"] = _bounds(w_est)
            n = min(len(w_est), len(w_true))
            w_loc_all.append(w_est[:n] - w_true[:n])
            entry["localisation_part"] = _bounds(w_est[:n] - w_true[:n])
        runs.append(entry)
    return runs, w_gt_all, w_loc_all, w_ctrl_all, default_loc


def _controller_view(mpc: MpcParams, robot: Any, w_ctrl: np.ndarray) -> tuple[dict[str, Any], str | None]:
    """Each candidate W from the residuals the controller sees, tried in the tube design; the first
    that the design accepts is selected. When the bound fails, how far it is from the design."""
    cands = w_candidates(w_ctrl)
    report: dict[str, Any] = {}
    selected: str | None = None
    for name, wv in cands.items():
        ok, status = _feasible(mpc, robot, wv)
        report[name] = {"w_x_m": float(wv[0]), "w_y_m": float(wv[1]), "w_theta_deg": float(math.degrees(wv[2])),
                        "inside_fraction": float(np.mean(np.all(np.abs(w_ctrl) <= wv + 1e-12, axis=1))),
                        "design": status}
        if ok and selected is None:
            selected = name
    bound_name = next(iter(cands))
    if selected != bound_name:
        # the largest feasible fraction of the bound, and the E (all three half-widths) it would need
        wb = cands[bound_name]
        report[bound_name]["largest_feasible_scale"] = _bisect(lambda x: _feasible(mpc, robot, x * wb)[0], 0.0, 1.0)
        e_need = _bisect(lambda x: not _feasible(mpc, robot, wb, x)[0], 1.0, 3.0)
        report[bound_name]["E_scale_needed"] = (e_need if e_need < 2.99 else None)
    return report, selected


def _design_feasibility(mpc: MpcParams, robot: Any, candidates: dict[str, np.ndarray]) -> dict[str, Any]:
    """The tube design with each candidate W: ok (terminal set size) or why not."""
    feasibility = {}
    for name, wv in candidates.items():
        prm = dataclasses.replace(mpc, w_max=(float(wv[0]), float(wv[1]), float(math.degrees(wv[2]))))
        try:
            d = design_tube_mpc(prm, robot)
            feasibility[name] = {"status": "ok", "terminal_facets": d.report["terminal_set"]["facets"],
                                 "terminal_iterations": d.report["terminal_set"]["iterations"]}
        except TubeDesignError as exc:
            feasibility[name] = {"status": exc.report.get("status", "failed"), "error": str(exc)}
    return feasibility


def _markdown(result: dict[str, Any], runs: list[dict[str, Any]], w_gt: np.ndarray, w_loc: np.ndarray,
              mpc: MpcParams, figs: list[Any]) -> str:
    """results.md: every source of w, the book's numbers, the chosen W and its design."""
    plant_model, controller, ts, seed = result["plant_model"], result["controller"], result["ts"], result["seed"]
    feasibility = result["design_feasibility"]
    lines = ["# Additive uncertainty W (Section 2.7.3)", "",
             f"Plant model: {plant_model}; controller {controller}; Ts = {ts} s; nominal slip {list(mpc.nominal_slip)}; "
             f"seed {seed}.", "",
             "| source | w_x [m] | w_y [m] | w_theta [deg] | samples |", "|---|---|---|---|---|"]
    for r_ in runs:
        lines.append(f"| {r_['scenario']}/{r_['terrain']}/{r_['localization']} (true error) | {_fmt(r_['true_error'])} | "
                     f"{r_['true_error'].get('n', 0)} |")
        if "estimated_error" in r_:
            lines.append(f"| {r_['scenario']}/{r_['terrain']}/{r_['localization']} (estimated error) | "
                         f"{_fmt(r_['estimated_error'])} | {r_['estimated_error'].get('n', 0)} |")
    lines.append(f"| all ground-truth runs | {_fmt(result['simulated_ground_truth'])} | {w_gt.shape[0]} |")
    lines.append(f"| localisation part (VO+VC - truth) | {_fmt(result['localisation_enlargement'])} | {w_loc.shape[0]} |")
    for k, v in result["book_sampling"].items():
        lines.append(f"| book sampling {k} | {_fmt(v)} | {v.get('n', 0)} |")
    c = result["chosen_W_half_widths"]
    cl = result["with_localisation_W_half_widths"]
    lines += ["", "Book (Ts = 0.1 s, Table 2.2 sampling): w_x in [-0.028, 0.023] m, w_y in [-0.021, 0.022] m, "
              "w_theta in [-0.97, 1.03] deg; used in 5.4: +-0.0035 m, +-0.25 deg.", "",
              f"Chosen W ({result['rule']}): |w_x| <= {c['w_x_m']:.4f} m, |w_y| <= {c['w_y_m']:.4f} m, "
              f"|w_theta| <= {c['w_theta_deg']:.3f} deg. Configured (mpc_controller.w_max): "
              f"{list(mpc.w_max)}. Tube design with it (N = {mpc.horizon}): {feasibility['chosen']['status']}.", "",
              f"Enlarged for the VO+VC localisation error ({MARGIN} x (truth part + largest |w_vo - w_gt|)): "
              f"|w_x| <= {cl['w_x_m']:.4f} m, |w_y| <= {cl['w_y_m']:.4f} m, |w_theta| <= {cl['w_theta_deg']:.3f} deg; "
              f"tube design with it: {feasibility['with_localisation']['status']}.", "", "Figures (beside this file): " + ", ".join(Path(f).name for f in figs)]
    return "\n".join(lines + _controller_view_lines(result["controller_view"], result)) + "\n"


def _controller_view_lines(view: dict[str, Any], result: dict[str, Any]) -> list[str]:
    """results.md's section on W as the controller sees it."""
    cand_report, selected = view["candidates"], view["selected"]
    lines = ["", f"## W as the controller sees it ({result['localization']} localisation, slip source "
                 f"{result['slip_source']})", "",
             "| candidate | w_x [m] | w_y [m] | w_theta [deg] | residuals inside | tube design |", "|---|---|---|---|---|---|"]
    for name, c_ in cand_report.items():
        lines.append(f"| {name} | {c_['w_x_m']:.4f} | {c_['w_y_m']:.4f} | {c_['w_theta_deg']:.3f} | "
                     f"{100 * c_['inside_fraction']:.1f} % | {c_['design']} |")
    cb = cand_report[next(iter(cand_report))]
    if "largest_feasible_scale" in cb:
        lines.append("")
        lines.append(f"The bound fails the design: feasible up to {cb['largest_feasible_scale']:.2f} x the bound; "
                     + (f"E x {cb['E_scale_needed']:.2f} would accept it." if cb.get("E_scale_needed")
                        else "no E up to 3 x accepts it."))
    lines.append(f"Selected: {selected} (a bound only if it is the first row; otherwise a percentile, not a bound).")
    return lines


def main(out_dir: Path, seed: int = 0, quiet: bool = False, bag: str | None = None,
         controller: str = "fl", slip_source: str = "auto", profile: str | None = None) -> int:

    from fitorobot_nav.app.launch import load_config
    from fitorobot_nav.reporting.mpc_plots import plot_uncertainty

    cfg = load_config(None, profile)
    robot = cfg.robot
    mpc = cfg.controller_config("mpc").params
    assert isinstance(mpc, MpcParams)
    ts, b = cfg.controller.period_s, cfg.robot.b
    if bag is not None:
        return bag_main(Path(bag), out_dir, ts, b, mpc)
    plant_model = cfg.plant.model  # the configured plant (terramechanics by default)
    runs, w_gt_all, w_loc_all, w_ctrl_all, default_loc = _simulate(cfg, controller, seed, quiet, mpc, slip_source)
    w_gt = np.vstack(w_gt_all)
    w_loc = np.vstack(w_loc_all) if w_loc_all else np.zeros((0, 3))
    rng = np.random.Generator(np.random.PCG64(seed))
    book = {f"{name}_ts{t:g}": book_sampling(rng, t, robot, near_reference=near)
            for t in (0.1, ts) for name, near in (("table_2_2", False), ("near_reference", True))}
    model_part = np.max(np.abs(w_gt), axis=0)
    loc_part = np.max(np.abs(w_loc), axis=0) if w_loc.size else np.zeros(3)
    chosen = MARGIN * model_part
    with_loc = MARGIN * (model_part + loc_part)
    feasibility = _design_feasibility(mpc, robot, {"chosen": chosen, "with_localisation": with_loc})
    w_ctrl = np.vstack(w_ctrl_all) if w_ctrl_all else w_gt
    cand_report, selected = _controller_view(mpc, robot, w_ctrl)
    result: dict[str, Any] = {
        "plant_model": plant_model, "controller": controller, "ts": ts, "seed": seed,
        "nominal_slip": list(mpc.nominal_slip),
        "runs": runs,
        "simulated_ground_truth": _bounds(w_gt),
        "localisation_enlargement": _bounds(w_loc),
        "book_sampling": {k: _bounds(v["w"]) for k, v in book.items()},
        "chosen_W_half_widths": {"w_x_m": float(chosen[0]), "w_y_m": float(chosen[1]),
                                 "w_theta_deg": float(math.degrees(chosen[2]))},
        "with_localisation_W_half_widths": {"w_x_m": float(with_loc[0]), "w_y_m": float(with_loc[1]),
                                            "w_theta_deg": float(math.degrees(with_loc[2]))},
        "design_feasibility": feasibility,
        "slip_source": slip_source, "localization": default_loc,
        "controller_view": {"residuals": _bounds(w_ctrl), "candidates": cand_report, "selected": selected,
                            "rule": "the first of the candidates (bound, max, p99, p95) for which the tube design "
                                    "(configured E, U and N) satisfies Assumption 4 and has a terminal set"},
        "configured_W_half_widths": {"w_x_m": mpc.w_max[0], "w_y_m": mpc.w_max[1], "w_theta_deg": mpc.w_max[2]},
        "rule": f"W = {MARGIN} x max |w| of the ground-truth runs (plant/model mismatch and slip-estimate noise), "
                "per component; the VO+VC localisation enlargement is reported with the design's feasibility",
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(json.dumps(result, indent=1) + "\n")
    figs = plot_uncertainty(w_gt, w_loc, {k: v["w"] for k, v in book.items()}, book[f"table_2_2_ts{0.1:g}"], chosen,
                            out_dir)
    md = _markdown(result, runs, w_gt, w_loc, mpc, figs)
    (out_dir / "results.md").write_text(md)
    print(md)  # the command prints the final folder (out_dir is its temporary copy)
    return 0
