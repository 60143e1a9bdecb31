"""Figures in docs/*.md that come from runs: each sits in a generated block that names the
command that printed it and the commit it ran on, and is regenerated here.

    python3 -m fitorobot_nav.app.doc_figures               # regenerate every block in docs/
    python3 -m fitorobot_nav.app.doc_figures --only KEY    # regenerate one block
    python3 -m fitorobot_nav.app.doc_figures --show KEY    # print one block's text

A block is

    <!-- figures KEY: printed by `python3 -m fitorobot_nav.app.doc_figures --show KEY` on commit HASH -->
    ...
    <!-- figures end -->

and its text names the user's commands (``fitorobot-nav run ...``) whose figures it quotes:
each run is that command's in-process run (seed 0), with a tap on /controller/diagnostics
for the tube certificate's steps (what the summary counts, with their times). The
experiments' tables are docs/results.md's generated part (:mod:`fitorobot_nav.reporting.results_doc`).
tests/test_doc_figures.py checks every block's command and commit, and the default run's
blocks against a default run.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import subprocess
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fitorobot_nav.app.launch import RunOptions, load_config, run

DOCS = Path(__file__).resolve().parents[2] / "docs"
BEGIN = re.compile(r"<!-- figures (?P<key>[a-z0-9-]+): printed by `(?P<command>[^`]+)` "
                   r"on commit (?P<commit>[0-9a-f]{7,40}(?:\+changes)?) -->\n")
END = "<!-- figures end -->"


def show_command(key: str) -> str:
    return f"python3 -m fitorobot_nav.app.doc_figures --show {key}"


@dataclass(frozen=True)
class Step:
    """A tube MPC step whose one-step mismatch left W, or whose parameters left the design's box."""

    t: float
    outside_w: bool
    clipped: bool  # the reference over the preview (or the slip) left the certified box: clipped
    v_ref: float  # the reference speed at the step [m/s]


@dataclass(frozen=True)
class Measured:
    """One run's summary, its plan's duration and the certificate's steps by time."""

    summary: Mapping[str, Any]
    plan_s: float
    steps: tuple[Step, ...]


def measure(opts: RunOptions, overlay: Mapping[str, Any] | None = None) -> Measured:
    """``opts`` run in process (``overlay``: localiser parameters replaced, as a --config file would)."""
    from fitorobot_msgs_py import ControllerDiagnostics, sec_from_time

    rows: list[tuple[float, float | None, bool]] = []

    def tap(bus: Any) -> None:
        def on(m: Any) -> None:
            d = dict(zip(m.keys, m.values))
            rows.append((sec_from_time(m.header.stamp), d.get("mismatch_margin"), bool(m.params_clipped)))

        bus.create_node("doc_figures_tap").create_subscription(ControllerDiagnostics, "/controller/diagnostics", on)

    cfg = load_config(opts.config, opts.profile)
    if overlay:
        cfg = dataclasses.replace(cfg, localiser=dataclasses.replace(cfg.localiser, **overlay))
    r = run(opts, cfg, bus_hooks=[tap])
    t, v = r.table["t"], 0.5 * (r.table["v_r_ref"] + r.table["v_l_ref"])
    steps = tuple(Step(ts, margin is not None and margin < -1e-9, clipped, float(v[np.argmin(np.abs(t - ts))]))
                  for ts, margin, clipped in rows if clipped or (margin is not None and margin < -1e-9))
    return Measured(r.summary, float(r.trajectory.duration), steps)


def _pp(s: Mapping[str, Any]) -> str:
    sl = s["slip"]
    return (f"{sl['mae_right_pp']:.2f} / {sl['mae_left_pp']:.2f} percentage points, sign right "
            f"{100 * sl['sign_ok_right']:.0f} / {100 * sl['sign_ok_left']:.0f} %")


def _times(ts: list[float]) -> str:
    return ", ".join(f"{x:.2f}" for x in ts)


def certificate_sentence(m: Measured) -> str:
    """Where the default run's tube certificate fails, and why, from its steps."""
    c = m.summary["certificate"]
    out = [s.t for s in m.steps if s.outside_w]
    clipped = [s for s in m.steps if s.clipped]
    in_box = [s.t for s in m.steps if s.outside_w and not s.clipped]
    return (f"the tube certificate (the one-step mismatch inside W) holds in {c['mismatch_inside_W_steps']} of "
            f"{c['mismatch_checked_steps']} steps ({100 * c['mismatch_inside_W_fraction']:.1f} %). The "
            f"{len(out)} steps outside W are at t = {_times(out)} s: {len(out) - len(in_box)} of them among the "
            f"{len(clipped)} steps where the reference over the controller's preview leaves the design's box "
            f"and is clipped (from t = {clipped[0].t:.2f} s on: the final stop, the plan ends at {m.plan_s:.2f} s; "
            f"summary `certificate.params_clipped_steps` {c['params_clipped_steps']}), the other {len(in_box)} "
            f"inside the box, at t = {_times(in_box)} s, while the robot accelerates from rest "
            f"(reference speed {', '.join(f'{s.v_ref:.2f}' for s in m.steps if s.outside_w and not s.clipped)} m/s)"
            if clipped else
            f"the tube certificate (the one-step mismatch inside W) holds in {c['mismatch_inside_W_steps']} of "
            f"{c['mismatch_checked_steps']} steps ({100 * c['mismatch_inside_W_fraction']:.1f} %); the "
            f"{len(out)} steps outside W are at t = {_times(out)} s (the plan ends at {m.plan_s:.2f} s); no step's "
            "reference leaves the design's box"
            if out else
            # issue 25: W a bound, the stop inside the design (a certified stopping mode)
            f"the tube certificate (the one-step mismatch inside W{' a bound' if c.get('W_coverage_level') == 1.0 else ''}) "
            f"holds in {c['mismatch_inside_W_steps']} of {c['mismatch_checked_steps']} steps, and no step leaves the "
            f"certified ranges (summary `certificate.params_clipped_steps` {c['params_clipped_steps']}; the start and "
            "the final stop run in the stopping mode, docs/mpc.md)")


def _results_default(runs: Mapping[str, Measured]) -> str:
    m = runs["default"]
    return (f"- The default run (`fitorobot-nav run`): slip error against the truth after the first 5 s, right / "
            f"left, {_pp(m.summary)}; {certificate_sentence(m)}.\n")


def _slip_runs(runs: Mapping[str, Measured]) -> str:
    d, u = runs["default"].summary, runs["sand-u-shape"].summary
    sq = {k: runs[k].summary["localization"]["relative_error_pct"] for k in ("square-wo", "square-wo-model", "square-wo-book")}
    return ("| what | command | figure |\n|---|---|---|\n"
            "| default run, slip error R / L after 5 s (vs the true slip, while the track moves) | "
            f"`fitorobot-nav run` | {_pp(d)} |\n"
            "| sand U-shape (no radar at 0.3 m/s: the camera scale from the calibration prior) | "
            f"`fitorobot-nav run --scenario u-shape --terrain sand` | {_pp(u).replace(' percentage points', ' pp')} |\n"
            "| wheel odometry on the square, final error / distance | `fitorobot-nav run --scenario square "
            f"--localization wheel-odometry --controller fl` | {sq['square-wo']:.2f} % online, "
            f"{sq['square-wo-model']:.2f} % with `localiser.wheel_odometry_slip: model` (a `--config` overlay), "
            f"{sq['square-wo-book']:.1f} % with `--profile book` |\n")


def _results_square(runs: Mapping[str, Measured]) -> str:
    sq = {k: runs[k].summary["localization"]["relative_error_pct"] for k in ("square-wo", "square-wo-model", "square-wo-book")}
    return (f"- Wheel odometry on the square: {sq['square-wo']:.2f} % final error / distance with the online "
            f"radar+gyro slip, {sq['square-wo-model']:.2f} % with the slip model calibrated on another drive "
            f"(`localiser.wheel_odometry_slip: model`; `experiment calibrate`), {sq['square-wo-book']:.1f} % with "
            "`--profile book` (`fitorobot-nav run --scenario square --localization wheel-odometry --controller fl`).\n")


_SQUARE = {"scenario": "square", "localization": "wheel-odometry", "controller": "fl"}
#: the runs the blocks quote: name -> (options, localiser overlay)
RUNS: Mapping[str, tuple[Mapping[str, Any], Mapping[str, Any] | None]] = {
    "default": ({}, None),
    "sand-u-shape": ({"scenario": "u-shape", "terrain": "sand"}, None),
    "square-wo": (_SQUARE, None),
    "square-wo-model": (_SQUARE, {"wheel_odometry_slip": "model"}),
    "square-wo-book": ({**_SQUARE, "profile": "book"}, None),
}


@dataclass(frozen=True)
class Block:
    doc: str  # the file under docs/
    runs: tuple[str, ...]  # the RUNS it quotes
    render: Callable[[Mapping[str, Measured]], str]


BLOCKS: Mapping[str, Block] = {
    "results-default-run": Block("results.md", ("default",), _results_default),
    "results-square-wheel-odometry": Block("results.md", ("square-wo", "square-wo-model", "square-wo-book"),
                                           _results_square),
    "slip-runs": Block("slip.md", ("default", "sand-u-shape", "square-wo", "square-wo-model", "square-wo-book"),
                       _slip_runs),
}


def measure_runs(names: tuple[str, ...], given: Mapping[str, Measured] | None = None) -> dict[str, Measured]:
    out = dict(given or {})
    for name in names:
        if name not in out:
            opts, overlay = RUNS[name]
            out[name] = measure(RunOptions(**opts), overlay)
    return out


def splice(text: str, key: str, body: str, commit: str) -> str:
    """``text`` with block ``key``'s body replaced (its header naming the command and ``commit``)."""
    found = [m for m in BEGIN.finditer(text) if m.group("key") == key]
    if len(found) != 1:
        raise ValueError(f"block {key!r} appears {len(found)} times (once expected)")
    start, end = found[0].start(), text.index(END, found[0].end())
    head = f"<!-- figures {key}: printed by `{show_command(key)}` on commit {commit} -->\n"
    return text[:start] + head + body + text[end:]


def commit_of(root: Path) -> str:
    """HEAD's short hash, ``+changes`` when the working tree differs from it (figures from
    uncommitted code say so)."""
    git = ["git", "-C", str(root)]
    head = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    dirty = subprocess.run([*git, "status", "--porcelain", "--untracked-files=no", "--", "fitorobot_nav", "config"],
                           capture_output=True, text=True, check=True).stdout.strip()
    return head + ("+changes" if dirty else "")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python3 -m fitorobot_nav.app.doc_figures", description=__doc__.split("\n\n")[0])
    p.add_argument("--show", metavar="KEY", choices=tuple(BLOCKS), help="print this block's text, write nothing")
    p.add_argument("--only", nargs="+", metavar="KEY", choices=tuple(BLOCKS), help="regenerate these blocks only")
    p.add_argument("--docs", default=str(DOCS), help="the docs folder")
    args = p.parse_args(argv)
    keys = (args.show,) if args.show else tuple(args.only or BLOCKS)
    runs = measure_runs(tuple(dict.fromkeys(r for k in keys for r in BLOCKS[k].runs)))
    if args.show:
        print(BLOCKS[args.show].render(runs), end="")
        return 0
    commit = commit_of(Path(args.docs).resolve().parent)
    for key in keys:
        path = Path(args.docs) / BLOCKS[key].doc
        path.write_text(splice(path.read_text(encoding="utf-8"), key, BLOCKS[key].render(runs), commit), encoding="utf-8")
        print(f"{path}: {key} regenerated (commit {commit})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
