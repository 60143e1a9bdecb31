"""The headline table of issue 24 (docs/results.md, docs/nav2.md) from a sweep of
config/sweeps/nav2.yaml: per route and terrain, every controller's path figures (means with
95 % bootstrap intervals), the goals reached, and the tube MPC's cross-track error against
Nav2's followers as ratios with the paired interval of MPC - k x follower (k = 0.5 for RPP,
0.7 for MPPI: the issue's targets).

    python3 -m fitorobot_nav.app.nav2_table OUT_DIR [--splice docs/results.md] [--command TEXT]
    python3 -m fitorobot_nav.app.nav2_table --spec SPEC --store STORE [--seeds N] [--spec ...] [--splice ...]

(several --spec, each with its own --store and --seeds in the same order: one table of their runs)
"""

from __future__ import annotations

import argparse
import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from fitorobot_nav.app.sweep.stats import describe_columns

BEGIN = "<!-- nav2 headline: generated, begin (python3 -m fitorobot_nav.app.nav2_table) -->"
END = "<!-- nav2 headline: generated, end -->"
ORDER = ("oc", "fl", "lmi", "mpc", "rpp", "rpp-tuned", "mppi", "mppi-tuned")
FIGS = (("path.mean_abs_cross_track_m", "mean cross-track [m]", 1.0, 3),
        ("path.p95_abs_cross_track_m", "p95 cross-track [m]", 1.0, 3),
        ("path.mean_abs_heading_error_deg", "heading error [deg]", 1.0, 2),
        ("path.time_to_goal_s", "time to goal [s]", 1.0, 1),
        ("path.track_energy_j", "energy [kJ]", 1e-3, 2),
        ("path.final_position_error_m", "final error [m]", 1.0, 3),
        ("declared_s", "declared at [s]", 1.0, 1))
PERIOD_S = 0.05  # the followers' period: the declared time is the run's end less the stopped ticks
FOLLOWERS = ("rpp", "rpp-tuned", "mppi", "mppi-tuned")
TARGETS = (("rpp", 0.5), ("mppi", 0.7), ("rpp-tuned", 0.5), ("mppi-tuned", 0.7))
CT = "path.mean_abs_cross_track_m"


def _declared(r: Mapping[str, Any]) -> float:
    """When a follower's own goal check stopped it: the run's end less its goal_reached ticks."""
    n = _num(r.get("controller_status.goal_reached"))
    return _num(r.get("sim_time_s")) - n * PERIOD_S if math.isfinite(n) and n > 0 else math.nan


def _num(v: Any) -> float:
    try:
        return float(v) if v not in (None, "") else math.nan
    except ValueError:
        return math.nan


def read_runs(out: Path) -> list[dict[str, str]]:
    with open(out / "runs.csv", encoding="utf-8") as f:
        return [r for r in csv.DictReader(f) if r.get("status") != "failed"]


def _fmt(st: Mapping[str, float], scale: float, nd: int) -> str:
    if not math.isfinite(st["mean"]):
        return "-"
    m, lo, hi = st["mean"] * scale, st["ci_low"] * scale, st["ci_high"] * scale
    if math.isfinite(lo) and math.isfinite(hi):
        return f"{m:.{nd}f} [{lo:.{nd}f}, {hi:.{nd}f}]"
    return f"{m:.{nd}f}"


def tables(runs: Sequence[Mapping[str, Any]]) -> str:
    contexts = sorted({(r["scenario"], r["terrain"]) for r in runs})
    lines = ["Means with 95 % bootstrap intervals (BCa, app/sweep/stats.py); figures from the true pose "
             "against the geometric path, until the goal is reached (the true position within 0.25 m of "
             "the path's end). Goals reached: Nav2's outcome goal_reached (the planner's SimpleGoalChecker "
             "on the fused estimate, /odom; docs/planning.md), time to goal its time; final error: the true "
             "position's distance to the goal at the run's end; declared: the follower's own goal check "
             "stopped it.", ""]
    for scen, ter in contexts:
        sel = [r for r in runs if r["scenario"] == scen and r["terrain"] == ter]
        ctrls = [c for c in ORDER if any(r["controller"] == c for r in sel)]
        seeds = sorted({int(r["seed"]) for r in sel})
        lines += [f"**{scen}, {ter}** (seeds {_seed_text(seeds)})", "",
                  "| controller | " + " | ".join(h for _, h, _, _ in FIGS) + " | goals reached |",
                  "|---" * (len(FIGS) + 2) + "|"]
        for c in ctrls:
            rows = [r for r in sel if r["controller"] == c]
            st = describe_columns({f: [_declared(r) if f == "declared_s" else _num(r.get(f)) for r in rows]
                                   for f, _, _, _ in FIGS})
            goals = sum(_num(r.get("path.goal_reached")) == 1.0 for r in rows)
            declared = sum(_num(r.get("controller_status.goal_reached")) > 0 for r in rows)
            dec = f", declared {declared}" if c in FOLLOWERS else ""
            lines.append(f"| {c} | " + " | ".join(_fmt(st[f], s, nd) for f, _, s, nd in FIGS)
                         + f" | {goals}/{len(rows)}{dec} |")
        lines += ["", ratio_table(sel), "", paired_table(sel), ""]
    if len(contexts) > 1:
        lines += ["**Pooled over the routes and terrains** (pairs: route, terrain, seed)", "",
                  ratio_table(runs, pooled=True), ""]
    return "\n".join(lines)


def _seed_text(seeds: Sequence[int]) -> str:
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}, {len(seeds)} per cell" if len(seeds) > 1 else f"{seeds[0]}, 1 per cell"
    return ", ".join(map(str, seeds))


def ratio_table(sel: Sequence[Mapping[str, Any]], pooled: bool = False) -> str:
    """MPC's mean cross-track error over each follower's, and the paired interval of MPC - k x it
    (pairs: the same seed; ``pooled``: the same route, terrain and seed)."""
    by: dict[str, dict[Any, float]] = {}
    for r in sel:
        key: Any = (r["scenario"], r["terrain"], int(r["seed"])) if pooled else int(r["seed"])
        by.setdefault(r["controller"], {})[key] = _num(r.get(CT))
    if "mpc" not in by:
        return ""
    out = ["| MPC mean cross-track vs | ratio of means | target | paired MPC - k x it [m], 95 % | met |",
           "|---|---|---|---|---|"]
    for name, k in TARGETS:
        if name not in by:
            continue
        seeds = sorted(set(by["mpc"]) & set(by[name]))
        if not seeds:
            continue
        d = [by["mpc"][s] - k * by[name][s] for s in seeds]
        st = describe_columns({"d": d})["d"]
        mm = sum(by["mpc"][s] for s in seeds) / len(seeds)
        mf = sum(by[name][s] for s in seeds) / len(seeds)
        met = "yes" if st["ci_high"] < 0 else ("no" if st["ci_low"] > 0 else "not resolved")
        out.append(f"| {name} | {mm / mf:.2f} | <= {k} | {st['mean']:+.4f} [{st['ci_low']:+.4f}, "
                   f"{st['ci_high']:+.4f}] | {met} |")
    return "\n".join(out)


BOOK = ("oc", "fl", "lmi", "mpc")


def paired_table(sel: Sequence[Mapping[str, Any]]) -> str:
    """Every book controller against each Nav2 follower: the paired mean difference of the mean
    cross-track error (book - follower, the same seed) with its 95 % interval; negative: the
    book's controller is closer to the path."""
    by: dict[str, dict[int, float]] = {}
    for r in sel:
        by.setdefault(r["controller"], {})[int(r["seed"])] = _num(r.get(CT))
    book = [c for c in BOOK if c in by]
    fol = [f for f in FOLLOWERS if f in by]
    if not book or not fol:
        return ""
    out = ["| paired cross-track, book - Nav2 [m] | " + " | ".join(fol) + " |", "|---" * (len(fol) + 1) + "|"]
    for c in book:
        cells = []
        for f in fol:
            seeds = sorted(set(by[c]) & set(by[f]))
            d = [by[c][s] - by[f][s] for s in seeds]
            d = [x for x in d if math.isfinite(x)]
            if not d:
                cells.append("-")
                continue
            st = describe_columns({"d": d})["d"]
            iv = (f" [{st['ci_low']:+.4f}, {st['ci_high']:+.4f}]"
                  if math.isfinite(st["ci_low"]) and math.isfinite(st["ci_high"]) else "")
            cells.append(f"{st['mean']:+.4f}{iv}")
        out.append(f"| {c} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def read_store(spec_path: Path, store: Path, n_seeds: int | None = None) -> list[dict[str, Any]]:
    """The runs of ``spec_path``'s cells that are in the run store (a sweep's ``--store``), its
    first ``n_seeds`` seeds: what a partly run sweep has measured."""
    import json

    from fitorobot_nav.app.sweep.spec import load_spec, run_key

    spec = load_spec(spec_path)
    seeds = spec.seeds[:n_seeds] if n_seeds else spec.seeds
    keys = {run_key(c.digest, sd): (dict(c.values), sd) for c in spec.cells for sd in seeds}
    rows = []
    for f in sorted(store.glob("*.json")):
        d = json.loads(f.read_text())
        if d.get("key") in keys and d.get("status") != "failed":
            values, sd = keys[d["key"]]
            rows.append({**values, "seed": sd, "status": d["status"], **d["figures"]})
    return rows


def block(out: Path, command: str, rows: Sequence[Mapping[str, Any]] | None = None) -> str:
    runs = rows if rows is not None else read_runs(out)
    return f"{BEGIN}\n\n`{command}`\n\n{tables(runs)}\n{END}\n"


def splice(doc: str, generated: str) -> str:
    if BEGIN in doc and END in doc:
        a, b = doc.index(BEGIN), doc.index(END) + len(END)
        return doc[:a] + generated.rstrip("\n") + doc[b:]
    return doc.rstrip("\n") + "\n\n" + generated


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", default=None, help="the sweep's output folder (runs.csv)")
    ap.add_argument("--spec", action="append", default=[], help="with --store: the spec whose stored runs to table (repeatable)")
    ap.add_argument("--store", action="append", default=[], help="a sweep's run store (a partly run sweep), one per --spec")
    ap.add_argument("--seeds", action="append", type=int, default=[], help="with --store: the spec's first N seeds, one per --spec")
    ap.add_argument("--splice", default=None, help="replace the generated block in this markdown file")
    ap.add_argument("--command", default="fitorobot-nav sweep config/sweeps/nav2.yaml", help="the command shown")
    a = ap.parse_args(argv)
    if len(a.store) != len(a.spec) or (a.seeds and len(a.seeds) != len(a.spec)):
        ap.error("give one --store (and, if any, one --seeds) per --spec")
    rows = None
    if a.store:
        rows = []
        for k, (spec, store) in enumerate(zip(a.spec, a.store, strict=True)):
            rows += read_store(Path(spec), Path(store), a.seeds[k] if a.seeds else None)
    if rows is None and a.out is None:
        ap.error("give the sweep's output folder, or --spec and --store")
    text = block(Path(a.out or "."), a.command, rows)
    if a.splice:
        p = Path(a.splice)
        p.write_text(splice(p.read_text(encoding="utf-8"), text), encoding="utf-8")
    else:
        print(text)
    return 0


__all__: list[Any] = ["block", "main", "paired_table", "ratio_table", "splice", "tables"]

if __name__ == "__main__":
    raise SystemExit(main())
