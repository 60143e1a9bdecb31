"""``fitorobot-nav sweep SPEC.yaml [--out DIR] [--jobs N | --scheduler ADDRESS] [--resume]``.

Writes into ``--out`` (atomically, like every command: the folder appears whole when the
sweep ends): ``runs.parquet`` and ``runs.csv`` (one row per run: every factor, the seed,
the status, the error of a failed run and every summary figure), ``cells.csv`` (per cell
and figure: n, mean, std, 95 % bootstrap interval), ``comparisons.csv`` (paired
differences on shared seeds), ``results.md`` (the tables), ``sweep.json`` (counts,
executor, throughput) and one box/interval plot per figure. Each finished run is also
stored as it finishes in the run store (``--store``, default ``DIR.runs`` beside the
output folder), which ``--resume`` reads back.

Exit status: 0; 2 a bad spec or option; 3 the sweep finished but some runs failed (their
errors are in the tables); 130 interrupted (the finished runs stay in the store).
"""

from __future__ import annotations

import csv
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fitorobot_nav.app.sweep.spec import SweepSpec, fmt_value, load_spec
from fitorobot_nav.app.sweep.task import RunTask, is_wall_clock, run_task, zero_if_missing

if TYPE_CHECKING:
    from fitorobot_nav.app.sweep.executors import ExecStats
    from fitorobot_nav.app.sweep.store import RunStore


def _factor_cell(v: Any) -> Any:
    """A factor's value as a table cell: scalars as they are, lists as JSON text."""
    return json.dumps(v) if isinstance(v, (list, tuple, dict)) else v


def build_rows(spec: SweepSpec, tasks: Sequence[Any], records: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per task, in the spec's order (whatever order the runs finished in)."""
    figure_names: dict[str, None] = {}
    for t in tasks:
        figure_names.update(dict.fromkeys(records[t.key].get("figures", {})))
    rows = []
    for t in tasks:
        rec = records[t.key]
        figs = rec.get("figures", {})
        row: dict[str, Any] = {"cell": t.cell, **{k: _factor_cell(v) for k, v in t.factors}, "seed": t.seed,
                               "key": t.key, "status": rec["status"], "reason": _reason(rec), "error": rec.get("error")}
        failed = rec["status"] == "failed"
        for f in figure_names:
            v = figs.get(f)
            if v is None and not failed and zero_if_missing(f):
                v = 0.0
            row[f] = None if v is None else float(v)  # missing (a failed run, a block the run has not): null
        row["task_wall_s"] = float(rec.get("task_wall_s", math.nan))
        rows.append(row)
    return rows


def _reason(rec: Mapping[str, Any]) -> str | None:
    """Why a run is not ok: a failed run's error, a degraded run's status reasons (None if ok)."""
    if rec.get("status", "ok") == "ok":
        return None
    if rec.get("error"):
        return str(rec["error"])
    reasons = rec.get("status_reasons")
    return "; ".join(reasons) if reasons else "(not recorded: a run stored by an older version)"


def figure_columns(rows: Sequence[Mapping[str, Any]], spec: SweepSpec) -> list[str]:
    if not rows:
        return []
    skip = {"cell", "seed", "key", "status", "reason", "error", *spec.factor_keys}
    return [k for k in rows[0] if k not in skip]


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    cols: dict[str, None] = {}
    for r in rows:
        cols.update(dict.fromkeys(r))
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(list(cols))
        for r in rows:
            # repr of a float is exact (shortest round trip); NaN and None are empty
            w.writerow(["" if (v is None or (isinstance(v, float) and math.isnan(v))) else
                        (repr(v) if isinstance(v, float) else v) for v in (r.get(c) for c in cols)])


def write_parquet(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.Table.from_pylist([dict(r) for r in rows]), path)


def _ci(s: Mapping[str, float], digits: int = 3) -> str:
    if not s or not s["n"]:
        return "-"
    m = f"{s['mean']:.{digits}f}"
    sd = "" if math.isnan(s["std"]) else f" +- {s['std']:.{digits}f}"
    ci = "" if math.isnan(s["ci_low"]) else f" [{s['ci_low']:.{digits}f}, {s['ci_high']:.{digits}f}]"
    return m + sd + ci


def _digits(figure: str) -> int:
    return 2 if figure.endswith(("_deg", "_pct")) else 3


def markdown(spec: SweepSpec, rows: Sequence[Mapping[str, Any]], cells: Sequence[Mapping[str, Any]],
             comps: Sequence[Mapping[str, Any]], info: Mapping[str, Any]) -> str:
    figs = [f for f in spec.figures]
    keys = list(spec.factor_keys)
    seeds = spec.seeds
    seed_text = (f"seeds {seeds[0]}..{seeds[-1]}" if list(seeds) == list(range(seeds[0], seeds[0] + len(seeds)))
                 else f"seeds {list(seeds)}")
    lines = [f"# Sweep {spec.name}", ""]
    if spec.description:
        lines += [spec.description.strip(), ""]
    lines += [f"Spec `{spec.path}`: {len(spec.cells)} cells x {len(seeds)} seeds ({seed_text}) = {len(rows)} runs; "
              f"{info['ok']} ok, {info['degraded']} degraded, {info['failed']} failed. Shared options: "
              f"{', '.join(f'{k}={fmt_value(v)}' for k, v in (spec.source.get('run') or {}).items()) or 'the defaults'}.",
              "", "Per cell: mean +- standard deviation over the seeds [95 % bootstrap confidence interval of the mean, "
              "BCa, scipy.stats.bootstrap]; n: runs with a value (failed runs left out).", ""]
    by = {(c["cell"], c["figure"]): c for c in cells}
    head = [*keys, "n", *[f"{f}{' (wall clock)' if is_wall_clock(f) else ''}" for f in figs]]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in spec.cells:
        n = max((int(by[(c.index, f)]["n"]) for f in figs if (c.index, f) in by), default=0)
        vals = [fmt_value(v) for _, v in c.values]
        lines.append("| " + " | ".join([*vals, str(n), *[_ci(by.get((c.index, f), {}), _digits(f)) for f in figs]])
                     + " |")
    missing = [f for f in figs if all(math.isnan(by.get((c.index, f), {"mean": math.nan})["mean"]) for c in spec.cells)]
    if missing:
        lines += ["", f"No run has a value of: {', '.join(missing)}."]
    if comps and spec.compare is not None:
        cmp_ = spec.compare
        ctx = [k for k in keys if k != cmp_.factor]
        lines += ["", f"## Paired comparisons of {cmp_.factor} (same seeds)", "",
                  "A - B per seed, on the seeds both ran; mean of the differences [95 % bootstrap interval]; "
                  "resolved: the interval excludes 0.", ""]
        head = [*ctx, "A - B", "figure", "pairs", "mean difference [95 % CI]", "resolved"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in comps:
            d = _digits(r["figure"]) + 1  # differences are smaller than the figures
            ci = ("-" if math.isnan(r["ci_low"]) else f"[{r['ci_low']:+.{d}f}, {r['ci_high']:+.{d}f}]")
            mean = "-" if math.isnan(r["mean_diff"]) else f"{r['mean_diff']:+.{d}f}"
            lines.append("| " + " | ".join([*(fmt_value(r.get(k)) for k in ctx), f"{r['a']} - {r['b']}", r["figure"],
                                            str(r["n_pairs"]), f"{mean} {ci}",
                                            f"yes: {r['verdict']}" if r["resolved"] else "no"]) + " |")
    failed = [r for r in rows if r["status"] == "failed"]
    if failed:
        lines += ["", "## Failed runs", "", "| cell | seeds | error |", "|---|---|---|"]
        groups: dict[tuple[int, str], list[int]] = {}
        for r in failed:
            groups.setdefault((r["cell"], str(r["error"])), []).append(r["seed"])
        for (ci_, e), ss in groups.items():
            lines.append(f"| {spec.cells[ci_].label()} | {', '.join(map(str, ss))} | {e[:300]} |")
    return "\n".join(lines) + "\n"


def plot_figures(spec: SweepSpec, rows: Sequence[Mapping[str, Any]], cells: Sequence[Mapping[str, Any]],
                 out: Path) -> list[Path]:
    """Per figure: a box plot of the runs of each cell, with the mean and its 95 % interval."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    by = {(c["cell"], c["figure"]): c for c in cells}
    varying = [k for k in spec.factor_keys if len({json.dumps(dict(c.values)[k]) for c in spec.cells}) > 1]
    labels = ["/".join(fmt_value(dict(c.values)[k]) for k in varying) or "all" for c in spec.cells]
    paths = []
    for f in spec.figures:
        data = [[r[f] for r in rows if r["cell"] == c.index and r["status"] != "failed"
                 and r.get(f) is not None and math.isfinite(r[f])] for c in spec.cells]
        if not any(data):
            continue
        fig, ax = plt.subplots(figsize=(max(5.0, 0.7 * len(labels) + 2.0), 4.2))
        pos = np.arange(1, len(labels) + 1)
        ax.boxplot([d if d else [math.nan] for d in data], positions=pos, widths=0.5, showfliers=True)
        for x, c in zip(pos, spec.cells):
            s = by.get((c.index, f))
            if s is None or not s["n"]:
                continue
            lo, hi = s["ci_low"], s["ci_high"]
            if math.isfinite(lo):
                ax.errorbar([x + 0.32], [s["mean"]], yerr=[[s["mean"] - lo], [hi - s["mean"]]], fmt="o", color="C3",
                            capsize=3, markersize=4)
            else:
                ax.plot([x + 0.32], [s["mean"]], "o", color="C3", markersize=4)
        ax.set_xticks(pos)
        ax.set_xticklabels(labels, rotation=30 if len(labels) > 4 else 0, ha="right" if len(labels) > 4 else "center",
                           fontsize=8)
        ax.set_ylabel(f)
        ax.set_title(f"{spec.name}: {f} by {' / '.join(varying) or 'cell'}\n(boxes: the runs; red: mean and its 95 % CI)",
                     fontsize=9)
        ax.grid(axis="y", alpha=0.3)
        fig.tight_layout()
        p = out / f"box_{f.replace('.', '_')}.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)
    return paths


def main(spec_path: str, out: str, jobs: int | None = None, scheduler: str | None = None, resume: bool = False,
         quiet: bool = False, store: str | None = None, plots: bool = True) -> int:
    """The command; ``plots=False`` leaves the box plots out (the bench, most tests)."""
    from fitorobot_nav.app.sweep import executors
    from fitorobot_nav.app.sweep.store import RunStore
    from fitorobot_nav.reporting.output import OutputFolder, write_json

    _check_executor(jobs, scheduler)
    spec = load_spec(spec_path)
    tasks = spec.tasks()
    with OutputFolder(out) as folder:  # checks --out before anything runs
        target = folder.target
        runs = RunStore(store if store is not None else target.with_name(target.name + ".runs"))
        records, retried_failed = _stored_records(runs, tasks, resume)
        reused = len(records)
        todo = [t for t in tasks if t.key not in records]
        where = executors.describe(jobs, scheduler)
        if not quiet:
            print(f"sweep {spec.name}: {len(tasks)} runs ({len(spec.cells)} cells x {len(spec.seeds)} seeds); "
                  f"{reused} already in the store, {len(todo)} to run on {where}", file=sys.stderr, flush=True)
        stats, wall, failed_now = _run_sweep(spec, tasks, todo, records, runs, jobs=jobs, scheduler=scheduler,
                                             where=where, resume=resume, quiet=quiet)
        rows = build_rows(spec, tasks, records)
        md, info, drawn = _write_tables(spec, rows, folder.path, plots)
        summary = {"spec": spec.path, "name": spec.name, "runs": len(tasks), "cells": len(spec.cells),
                   "seeds": list(spec.seeds), **info, "ran": len(todo), "reused": reused,
                   "failed_retried": retried_failed, "failed_this_call": failed_now,
                   **_throughput(stats, where, len(todo), wall), "store": str(runs.folder)}
        write_json(folder.path / "sweep.json", summary)
        final = folder.commit()
    print(md)
    rate = f", {summary['runs_per_minute']:.1f} runs/min" if summary["runs_per_minute"] else ""
    print(f"  runs: {len(tasks)} ({info['ok']} ok, {info['degraded']} degraded, {info['failed']} failed); ran "
          f"{len(todo)} on {where} in {wall:.1f} s{rate}; reused {reused} from the store"
          f"{f' ({retried_failed} failed ones run again)' if retried_failed else ''}; "
          f"lost-worker re-runs {stats.lost_worker_retries}")
    print(f"  wrote {final}/: runs.parquet, runs.csv, cells.csv, comparisons.csv, results.md, sweep.json"
          + "".join(f", {p.name}" for p in drawn))
    print(f"  per-run store: {runs.folder} (--resume reuses it)")
    return 3 if info["failed"] else 0


def _check_executor(jobs: int | None, scheduler: str | None) -> None:
    """``--jobs`` and ``--scheduler`` on their own and together (status 2 when wrong)."""
    from fitorobot_nav.app.sweep import executors
    from fitorobot_nav.params import ConfigError

    executors.check(jobs, scheduler)
    if scheduler is not None and scheduler != "local" and jobs is not None:
        raise ConfigError(f"--jobs {jobs} with --scheduler {scheduler}: the cluster's workers set the parallelism "
                          "(--jobs sizes only --scheduler local)")


def _stored_records(runs: RunStore, tasks: Sequence[RunTask], resume: bool) -> tuple[dict[str, dict[str, Any]], int]:
    """With ``resume``, the store's finished runs of the sweep by key, and how many failed ones will run again."""
    records: dict[str, dict[str, Any]] = {}
    retried_failed = 0
    if resume:
        for t in tasks:
            rec = runs.get(t.key)
            if rec is None:
                continue
            if rec.get("status") == "failed":
                retried_failed += 1  # a failure may have been the machine's: run it again
            else:
                records[t.key] = rec
    return records, retried_failed


def _run_sweep(spec: SweepSpec, tasks: Sequence[RunTask], todo: Sequence[RunTask], records: dict[str, dict[str, Any]],
               runs: RunStore, *, jobs: int | None, scheduler: str | None, where: str, resume: bool,
               quiet: bool) -> tuple[ExecStats, float, int]:
    """Run ``todo`` with a progress bar, each finished run stored and added to ``records``.

    Returns the executor's stats, the wall time and how many runs failed. On Ctrl-C, says
    how many runs the store holds and re-raises."""
    from tqdm import tqdm

    from fitorobot_nav.app.sweep import executors

    reused = len(records)
    bar = tqdm(total=len(todo), desc=f"sweep {spec.name} ({where})", unit="run", file=sys.stderr,
               disable=quiet or None, smoothing=0.1)
    failed_now = 0

    def on_result(t: Any, rec: dict[str, Any]) -> None:
        nonlocal failed_now
        runs.put(rec)  # stored as it finishes: --resume skips it after a crash or Ctrl-C
        records[t.key] = rec
        if rec["status"] == "failed":
            failed_now += 1
        bar.set_postfix_str(f"done {len(records) - reused}, failed {failed_now}", refresh=False)
        bar.update(1)

    t0 = time.perf_counter()
    try:
        stats = (executors.execute(run_task, todo, on_result, jobs=jobs, scheduler=scheduler) if todo
                 else executors.ExecStats("none (every run in the store)", 0))
    except KeyboardInterrupt:
        bar.close()
        kept = sum(runs.get(t.key) is not None for t in tasks)
        print(f"fitorobot-nav sweep: {kept} of the {len(tasks)} runs are in the store {runs.folder} "
              f"({kept - reused if resume else kept} finished by this call): run again with --resume",
              file=sys.stderr)
        raise
    finally:
        bar.close()
    return stats, time.perf_counter() - t0, failed_now


def _write_tables(spec: SweepSpec, rows: Sequence[Mapping[str, Any]], o: Path,
                  plots: bool) -> tuple[str, dict[str, int], list[Path]]:
    """The tables, results.md and (with ``plots``) the box plots into ``o``.

    Returns the markdown, the counts of ok, degraded and failed runs, and the plots drawn."""
    from fitorobot_nav.app.sweep.stats import cell_table, paired

    figs = figure_columns(rows, spec)
    cells = cell_table(rows, spec.cells, figs)
    cmp_ = spec.compare
    comps = paired(rows, spec.cells, cmp_.factor, cmp_.pairs, cmp_.figures) if cmp_ is not None else []
    info = {"ok": sum(r["status"] == "ok" for r in rows), "degraded": sum(r["status"] == "degraded" for r in rows),
            "failed": sum(r["status"] == "failed" for r in rows)}
    write_parquet(o / "runs.parquet", rows)
    write_csv(o / "runs.csv", rows)
    write_csv(o / "cells.csv", cells)
    write_csv(o / "comparisons.csv", comps)
    md = markdown(spec, rows, cells, comps, info)
    (o / "results.md").write_text(md, encoding="utf-8")
    drawn = plot_figures(spec, rows, cells, o) if plots else []
    return md, info, drawn


def _throughput(stats: ExecStats, where: str, ran: int, wall: float) -> dict[str, Any]:
    """sweep.json's executor and speed fields."""
    return {"executor": stats.executor, "where": where, "workers": stats.workers,
            "lost_worker_retries": stats.lost_worker_retries, "wall_time_s": wall, "startup_s": stats.startup_s,
            "runs_per_minute": (60.0 * ran / wall) if ran and wall > 0 else None,
            # the same without starting the cluster (Dask) and connecting to it
            "runs_per_minute_after_startup": (60.0 * ran / (wall - stats.startup_s))
            if ran and wall > stats.startup_s else None}
