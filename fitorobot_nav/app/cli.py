"""The ``fitorobot-nav`` command line.

    fitorobot-nav run [--config PATH] [--scenario ...] [--controller ...] [--terrain ...]
                      [--localization ...] [--slip-source ...] [--transport ...] [--duration S] [--seed N] [--out DIR]
                      [--ground-camera-outage START:END ...] [--record BAG.mcap] [--rate X]
    fitorobot-nav replay BAG.mcap [--rate X | --fast] [--localization ...] [--controller] [--out DIR]
    fitorobot-nav launch [--config PATH] [--transport dds|rclpy|inproc] [--duration S]
                         [--record BAG.mcap] [--out DIR] [--rate X]
    fitorobot-nav node KIND [--name NAME] [--params-file FILE] [--transport dds|rclpy]
    fitorobot-nav experiment NAME [--out DIR] [--seed N] [--slip-source ...] [--config PATH]
    fitorobot-nav sweep SPEC.yaml [--out DIR] [--jobs N | --scheduler ADDRESS] [--resume] [--store DIR]
    fitorobot-nav bench [--out DIR] [--quick] [--only PROVIDER ...]
    fitorobot-nav design lmi|tube-mpc [--config PATH] [--out DIR] [--no-cache]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fitorobot_nav.params import ConfigError
from fitorobot_nav.reporting.progress import progress_bar as _progress_bar  # its old name here

EXPERIMENTS = {
    "ekm-vs-ckm": "fitorobot_nav.app.experiments.ekm_vs_ckm:main",
    "controllers": "fitorobot_nav.app.experiments.controllers:main",
    "lmi-corners": "fitorobot_nav.app.experiments.corners:main",
    "localization": "fitorobot_nav.app.experiments.localization:main",
    "vo-speed": "fitorobot_nav.app.experiments.vo_speed:main",
    "uncertainty": "fitorobot_nav.app.experiments.uncertainty:main",
    "constraints": "fitorobot_nav.app.experiments.constraints:main",
    "calibrate": "fitorobot_nav.app.experiments.calibrate:main",
}


def _load(target: str):  # type: ignore[no-untyped-def]
    mod, attr = target.split(":")
    return getattr(importlib.import_module(mod), attr)


def _wrote(folder: Path, names: Sequence[str]) -> str:
    return f"  wrote {folder}{os.sep}: " + ", ".join(names)


def _foxglove(args: argparse.Namespace) -> Any:
    """The live Foxglove view of --foxglove [PORT] (None without the option)."""
    port = getattr(args, "foxglove", None)
    if port is None:
        return None
    from fitorobot_nav.reporting.foxglove_view import FoxgloveView

    try:
        view = FoxgloveView(port)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    except Exception as exc:  # the port is taken, or the server cannot start
        raise ConfigError(f"--foxglove {port}: cannot start the WebSocket server ({exc})") from None
    print(f"foxglove: live view on {view.url} (Foxglove: Open connection -> Foxglove WebSocket)", file=sys.stderr,
          flush=True)
    return view


def _foxglove_arg(p: argparse.ArgumentParser, what: str = "serve every topic live") -> None:
    p.add_argument("--foxglove", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help=f"{what} to Foxglove over WebSocket on localhost (default port 8765; 0: any free port). "
                        "The server speaks the WebSocket subprotocol foxglove.sdk.v1 (Foxglove app 2.x); a "
                        "client offering only foxglove.websocket.v1 (older clients) is refused")


def cmd_run(args: argparse.Namespace) -> int:
    from fitorobot_nav.app import launch
    from fitorobot_nav.app.plan import LaunchSettings, RunOptions, make_plan
    from fitorobot_nav.reporting.output import OutputFolder, summary_table, write_json, write_trajectory_csv

    opts = RunOptions(
        scenario=args.scenario, controller=args.controller, terrain=args.terrain,
        localization=args.localization, transport=args.transport, duration=args.duration,
        seed=args.seed, config=args.config, profile=args.profile,
        initial_error=(args.initial_error[0], args.initial_error[1], math.radians(args.initial_error[2])),
        slip_source=args.slip_source, ground_camera_outages=_outage_spans(args.ground_camera_outage),
        path=args.path or "",
    )
    record = _check_record(args)  # the options are validated once, by make_plan
    from fitorobot_nav.reporting.figure_worker import BackgroundFigures

    # checked before simulating; moved into place at the end. The plan (the configuration
    # loaded, every option checked: a bad one is one line, exit 2) is made before the figure
    # helper starts; it imports matplotlib on the other core while the run simulates.
    with OutputFolder(args.out) as out, contextlib.ExitStack() as helpers:
        plan = make_plan(opts, record=record, launch=LaunchSettings(rate=args.rate), out_dir=out.path)
        figures = helpers.enter_context(BackgroundFigures())
        progress = None if args.quiet else _progress_bar(f"{opts.scenario}/{opts.controller}/{opts.terrain}")
        view = _foxglove(args)
        try:
            result = launch.execute(plan, progress, bus_hooks=[view.attach] if view is not None else ())
        except launch.RunFailed as exc:
            return _keep_incomplete(out, exc.summary(), None if exc.result is None else exc.result.table, "run")
        finally:
            if view is not None:
                view.close()
        print(summary_table(result.summary), flush=True)  # the summary first, then the files, then the figures
        with out.writing("summary.json") as path:
            write_json(path, result.summary)
        with out.writing("trajectory.csv") as path:
            write_trajectory_csv(path, result.table)
        with out.writing("figures (trajectory.png, errors.png, track_speeds.png)"):
            plots = figures.draw(_with_terrain_map(result.table, result.summary), out.path, f"{result.summary['scenario']}, {opts.controller}, {opts.terrain}")
        folder = out.commit()
    print(_wrote(folder, ["summary.json", "trajectory.csv", *(p.name for p in plots)]))
    _print_recording(result.summary)
    return _recording_status(result.summary, _run_status(result.summary))


def _with_terrain_map(table: Any, summary: dict) -> Any:  # type: ignore[type-arg]
    """The table with the run's terrain map (file, soils' folder) for the trajectory figure."""
    tmap = summary.get("parameters", {}).get("plant", {}).get("terrain_map")
    if not tmap:
        return table
    from fitorobot_nav.app.launch import config_dir

    return {**table, "_terrain_map": tmap, "_terrains_dir": str(config_dir() / "terrains")}


def _outage_spans(texts: Sequence[str] | None) -> tuple[tuple[float, float], ...]:
    """--ground-camera-outage START:END (repeatable) as (start, end) pairs [s]; the ranges are
    checked by RunOptions.validate."""
    spans = []
    for text in texts or ():
        parts = text.split(":")
        try:
            if len(parts) != 2:
                raise ValueError
            spans.append((float(parts[0]), float(parts[1])))
        except ValueError:
            raise ConfigError(f"--ground-camera-outage {text!r} is not START:END in seconds "
                              "(0 <= START < END, e.g. 10:15)") from None
    return tuple(spans)


def _check_record(args: argparse.Namespace) -> Path | None:
    """--record (bags.paths.check_record_path) and the transport's environment
    (ROS_DOMAIN_ID, ROS 2 for rclpy) checked before anything starts."""
    if args.transport == "dds":
        from fitorobot_nav.runtime.dds import ros_domain_id

        ros_domain_id()
    elif args.transport == "rclpy":
        import importlib.util

        if importlib.util.find_spec("rclpy") is None:
            raise ConfigError("--transport rclpy needs ROS 2 (no module rclpy): pip install -e '.[ros2]' (README), "
                              "or source /opt/ros/jazzy/setup.bash, or use --transport dds")
    if args.record is None:
        return None
    from fitorobot_nav.bags.paths import check_record_path

    return check_record_path(args.record, args.out, overwrite=args.overwrite)


def _keep_incomplete(out, summary: dict, table, command: str) -> int:  # type: ignore[no-untyped-def,type-arg]
    """A failed or interrupted multi-process run: its summary (status, reasons, the true sim
    time), trajectory and node logs kept, never over a complete earlier output."""
    from fitorobot_nav.exitcodes import STATUS_EXIT
    from fitorobot_nav.reporting.output import write_json, write_trajectory_csv

    with out.writing("summary.json") as path:
        write_json(path, summary)
    names = ["summary.json"]
    if table is not None:
        with out.writing("trajectory.csv") as path:
            write_trajectory_csv(path, table)
        names.append("trajectory.csv")
    folder = out.commit_incomplete()
    if folder != out.target:
        print(f"  {out.target} holds a complete earlier run: left as it was", file=sys.stderr)
    print(_wrote(folder, [*names, "nodes/"]))
    _print_recording(summary)
    for reason in summary.get("status_reasons", []):
        print(f"fitorobot-nav {command}: {summary['status']}: {reason}", file=sys.stderr)
    return STATUS_EXIT.get(summary.get("status", "failed"), 1)


def _run_status(summary: dict) -> int:  # type: ignore[type-arg]
    """Exit status of a finished run: 0, or 3 when the run is marked degraded (its inputs
    were stale most of the time: see summary.json "status" / "status_reasons")."""
    from fitorobot_nav.exitcodes import STATUS_EXIT

    status = summary.get("status", "ok")
    for reason in summary.get("status_reasons", []) if status != "ok" else []:
        print(f"fitorobot-nav: warning: run {status}: {reason}", file=sys.stderr)
    return STATUS_EXIT.get(status, 1)


def _print_recording(summary: dict) -> None:  # type: ignore[type-arg]
    if "recording" in summary:
        from fitorobot_nav.bags.recorder import human_bytes

        rec = summary["recording"]
        print(f"  recorded {rec['messages']} messages on {rec['topics']} topics to {rec['path']} ({human_bytes(rec['bytes'])})")
        if rec.get("error"):
            print(f"fitorobot-nav: error: the recording stopped early: {rec['error']}", file=sys.stderr)


def _recording_status(summary: dict, rc: int) -> int:  # type: ignore[type-arg]
    """A bag that stopped early (a full disk) makes a finished run's exit status 3 (its outputs are kept)."""
    from fitorobot_nav.exitcodes import EXIT_DEGRADED

    return EXIT_DEGRADED if rc == 0 and (summary.get("recording") or {}).get("error") else rc


def _experiment_arguments(name: str, extra: Sequence[str]) -> dict[str, object]:
    """An experiment's own options: its module may define ``add_arguments(parser)``; the
    options left over by the common parser are parsed with it and passed to its ``main``."""
    mod = importlib.import_module(EXPERIMENTS[name].split(":")[0])
    add = getattr(mod, "add_arguments", None)
    if add is None:
        if extra:  # a user error: exit 2, as every other one
            raise ConfigError(f"experiment {name}: unrecognized arguments: {' '.join(extra)} "
                              "(it takes no options of its own; see 'fitorobot-nav experiment --help')")
        return {}
    p = argparse.ArgumentParser(prog=f"fitorobot-nav experiment {name}", add_help=False)
    add(p)
    known, rest = p.parse_known_args(list(extra))
    if rest:  # an option it does not declare: exit 2 like the experiments without options of their own
        raise ConfigError(f"experiment {name}: unrecognized arguments: {' '.join(rest)}")
    return vars(known)


def cmd_replay(args: argparse.Namespace) -> int:
    from fitorobot_nav.app.replay import ReplayOptions, replay_main

    rate = None if args.fast else args.rate
    view = _foxglove(args)
    hooks = []
    if view is not None:
        from functools import partial

        from fitorobot_nav.reporting.foxglove_view import bag_topics

        try:
            played = bag_topics(args.bag)
        except Exception:  # a bag without a readable summary: the graph's topics only (replay reports the damage)
            played = {}
        hooks.append(partial(view.attach, also=played))
    try:
        return int(replay_main(ReplayOptions(bag=Path(args.bag), rate=rate, out=Path(args.out),
                                             localization=args.localization, controller=args.controller,
                                             quiet=args.quiet, record=None if args.record is None else Path(args.record),
                                             overwrite=args.overwrite), bus_hooks=hooks))
    finally:
        if view is not None:
            view.close()


def cmd_launch(args: argparse.Namespace) -> int:
    """Every configured node as a process (dds, rclpy) or in this process (inproc); the same
    output folder rules and exit codes as ``run``."""
    from fitorobot_nav.app import launch
    from fitorobot_nav.app.plan import LaunchSettings, RunOptions, make_plan
    from fitorobot_nav.reporting.output import OutputFolder, summary_table, write_json, write_trajectory_csv

    opts = RunOptions(transport=args.transport, duration=args.duration, config=args.config, seed=args.seed,
                      controller=args.controller, path=args.path or "")
    record = _check_record(args)
    result: launch.RunResult | None
    with OutputFolder(args.out) as out:
        plan = make_plan(opts, launch.load_config(opts.config), record=record,
                         launch=LaunchSettings(args.rate, args.lease, args.on_hang), out_dir=out.path)
        view = _foxglove(args)
        hooks = [view.attach] if view is not None else []
        try:
            if args.transport == "inproc":
                result = launch.execute(plan, bus_hooks=hooks)
            else:
                outcome, result = launch.run_processes(plan, bus_hooks=hooks)
        finally:
            if view is not None:
                view.close()
        if args.transport != "inproc":
            if outcome.status != "ok":
                failed = launch.RunFailed(opts, outcome, result)
                return _keep_incomplete(out, failed.summary(), None if result is None else result.table, "launch")
        assert result is not None
        print(summary_table(result.summary), flush=True)
        with out.writing("summary.json") as path:
            write_json(path, result.summary)
        with out.writing("trajectory.csv") as path:
            write_trajectory_csv(path, result.table)
        folder = out.commit()
    print(_wrote(folder, ["summary.json", "trajectory.csv"] + (["nodes/"] if args.transport != "inproc" else [])))
    _print_recording(result.summary)
    return _recording_status(result.summary, _run_status(result.summary))


def cmd_node(args: argparse.Namespace) -> int:
    from fitorobot_nav.app.launcher import node_main

    return node_main(args.node_args)


def cmd_experiment(args: argparse.Namespace) -> int:
    import inspect

    from fitorobot_nav.reporting.output import OutputFolder

    if not 0 <= args.seed < 2**32:
        raise ConfigError(f"--seed {args.seed} out of range [0, 2^32)")
    if args.jobs is not None and args.jobs < 1:
        raise ConfigError(f"--jobs {args.jobs} must be >= 1")
    if args.profile is not None:
        from fitorobot_nav.app.launch import resolve_profile

        resolve_profile(args.profile)  # an unknown name stops here (exit 2)
    fn = _load(EXPERIMENTS[args.name])
    kwargs: dict[str, object] = dict(_experiment_arguments(args.name, getattr(args, "extra", [])))
    if args.profile is not None:
        if "profile" not in inspect.signature(fn).parameters:
            raise ConfigError(f"experiment {args.name} has no --profile")
        # a value handed down: every configuration the experiment loads, in this process and in
        # its workers (each task carries it), overlays it
        kwargs["profile"] = args.profile
    if "jobs" in inspect.signature(fn).parameters:
        kwargs["jobs"] = args.jobs
    if getattr(args, "bag", None) is not None:
        if args.name != "uncertainty":
            raise ConfigError("--bag applies to 'experiment uncertainty' only")
        kwargs["bag"] = args.bag
    if args.slip_source is not None:
        if "slip_source" not in inspect.signature(fn).parameters:
            raise ConfigError(f"experiment {args.name} has no --slip-source")
        kwargs["slip_source"] = args.slip_source
    if args.config is not None:
        if "config" not in inspect.signature(fn).parameters:
            raise ConfigError(f"experiment {args.name} has no --config")
        kwargs["config"] = args.config
    with OutputFolder(args.out) as out:
        with out.writing("the experiment's files"):
            rc = int(fn(out_dir=out.path, seed=args.seed, quiet=args.quiet, **kwargs) or 0)
        names = out.written()
        folder = out.commit()
    print(_wrote(folder, names))
    return rc


def cmd_sweep(args: argparse.Namespace) -> int:
    from fitorobot_nav.app.sweep.command import main as sweep_main

    return sweep_main(args.spec, args.out, jobs=args.jobs, scheduler=args.scheduler, resume=args.resume,
                      quiet=args.quiet, store=args.store)


def _add_sweep(sub: Any, fmt: type[argparse.HelpFormatter]) -> None:
    """The ``sweep`` command's options (fitorobot_nav/sweep/cli_args.py)."""
    from fitorobot_nav.app.sweep.cli_args import add_sweep_parser

    add_sweep_parser(sub, fmt).set_defaults(func=cmd_sweep)


def cmd_bench(args: argparse.Namespace) -> int:
    from fitorobot_nav.app.bench import PROVIDERS
    from fitorobot_nav.app.bench import main as bench_main

    only = tuple(args.only or ())
    bad = [n for n in only if n not in PROVIDERS]
    if bad:
        raise ConfigError(f"--only: {bad[0]!r} is not a provider; allowed: {', '.join(PROVIDERS)}")
    from fitorobot_nav.reporting.output import OutputFolder

    with OutputFolder(args.out) as out:  # checked before the (long) bench starts
        with out.writing("bench.json"):
            rc = int(bench_main(out_dir=out.path, quick=args.quick, only=only, shown_dir=out.target) or 0)
        out.commit()
    return rc


def cmd_design(args: argparse.Namespace) -> int:
    import json

    from fitorobot_nav.app.launch import cache_dir, load_config
    from fitorobot_nav.reporting.output import OutputFolder

    run_design = _load("fitorobot_nav.app.experiments.design_lmi:run_design")
    from fitorobot_nav.params import to_mapping

    cfg = load_config(args.config)  # validates every section, lmi_controller included
    params = cfg.controller_config("lmi").params  # lmi_controller.ts follows controller.period_s
    with OutputFolder(args.out) as out:  # a new design never sits beside an old figure
        print("design lmi: solving (4.40) with Clarabel unless the cache holds this design (about 20 s on "
              "2 cores when it does not)", file=sys.stderr, flush=True)
        with out.writing("design.json and the figures"):
            report = run_design({"lmi_controller": to_mapping(params)}, out_dir=out.path,
                                cache_dir=None if args.no_cache else cache_dir() / "lmi")
        names = out.written()
        folder = out.commit()
    keys = ("status", "cached", "mu", "solve_time_s", "wall_time_s", "psi_inside", "state_constraints_ok",
            "min_eigenvalues")
    print(json.dumps({k: report.get(k) for k in keys}, indent=2))
    print(_wrote(folder, names))
    if report.get("status") == "optimal":
        return 0
    print(f"fitorobot-nav: error: LMI design (4.40) not solved: status '{report.get('status')}'", file=sys.stderr)
    diag = report.get("infeasibility")
    if diag:
        print(f"  diagnosis: {diag.get('verdict', '')}", file=sys.stderr)
        print("  details (also in design.json 'infeasibility'):", file=sys.stderr)
        for k, v in diag.items():
            if k != "verdict":
                print(f"    {k}: {json.dumps(v)}", file=sys.stderr)
    return 2


EXIT_EPILOG = ("Exit status (fitorobot_nav/exitcodes.py): 0 ok; 1 failed (a node died, hung or was duplicated: "
               "summary.json 'status' failed); 2 bad option, parameter or environment; 3 the run finished but is "
               "marked degraded (its inputs were stale most of the time) or its bag stopped early; 130 interrupted "
               "(Ctrl-C); 143 terminated (SIGTERM). launch, and run on dds/rclpy, brake the robot on Ctrl-C or "
               "SIGTERM and keep summary.json, trajectory.csv and the node logs (status interrupted / terminated); "
               "an in-process run writes nothing then.")
OUT_HELP = ("output folder: replaced as a whole when the command finishes, so only a new or empty folder, or one an "
            "earlier run of ours wrote (it holds a .fitorobot-nav-output marker), is accepted; anything else (., '', "
            "/, home, a mount point, a git checkout, a folder with other files) is refused with exit 2 before "
            "anything runs")


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """--help shows every option's default (choices are listed by argparse itself), unless
    the help text already says what the default is."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if "(default" in text or "default:" in text:
            return text
        return super()._get_help_string(action)


def cmd_design_tube_mpc(args: argparse.Namespace) -> int:
    import json

    from fitorobot_nav.app.experiments.design_mpc import run_design
    from fitorobot_nav.app.launch import cache_dir, load_config
    from fitorobot_nav.core.control.errors import TubeDesignError
    from fitorobot_nav.reporting.output import OutputFolder

    cfg = load_config(args.config)
    with OutputFolder(args.out) as out:  # the same folder rules as every command
        print("design tube-mpc: designing (W, the terminal set) unless the cache holds this design",
              file=sys.stderr, flush=True)
        try:
            with out.writing("design.json and the figures"):
                report = run_design(cfg.controller_config("mpc"), out.path, None if args.no_cache else cache_dir())
        except TubeDesignError:
            out.commit()  # the failed design's report (design.json) is kept
            raise
        names = out.written()
        folder = out.commit()
    keys = ("status", "N", "W_half_widths", "spectral_radius", "terminal_set", "assumption_4", "timings", "cached")
    print(json.dumps({k: report.get(k) for k in keys}, indent=2))
    print(_wrote(folder, names))
    return 0


def cmd_design_tube_w(args: argparse.Namespace) -> int:
    """W of the tube MPC as a bound from MPC runs (app/experiments/design_w.py)."""
    import json

    from fitorobot_nav.app.experiments.design_w import main
    from fitorobot_nav.app.launch import SCENARIOS, TERRAINS, load_config

    for key, vals, allowed in (("--scenarios", args.scenarios, SCENARIOS), ("--terrains", args.terrains, TERRAINS)):
        bad = [v for v in vals if v not in allowed]
        if bad:
            raise ConfigError(f"{key}: {bad[0]!r} is not allowed (allowed: {', '.join(allowed)})")
    if not 1 <= args.seeds <= 1000 or not 1.0 <= args.margin <= 10.0 or not 0 <= args.first_seed < 2**31:
        raise ConfigError(f"--seeds {args.seeds} must be in [1, 1000], --first-seed {args.first_seed} in [0, 2^31) "
                          f"and --margin {args.margin} in [1, 10]")
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    res = main(load_config(args.config), Path(args.out), args.scenarios, args.terrains, seeds, args.margin)
    print(json.dumps({k: res[k] for k in ("rule", "W", "W_stop", "W_rest", "design", "config_values")}, indent=2))
    print(f"  wrote {Path(args.out) / 'w.json'}")
    return 0


def _add_run(sub: Any, fmt: type[argparse.HelpFormatter]) -> None:
    """The ``run`` command's options."""
    from fitorobot_nav.app.launch import SCENARIOS, TERRAINS
    from fitorobot_nav.core.control.registry import controller_names
    from fitorobot_nav.core.estimation.slip import SLIP_SOURCES
    from fitorobot_nav.nodes.localiser_node import LOCALIZATION_METHODS
    from fitorobot_nav.runtime.api import transport_names

    r = sub.add_parser("run", help="one full simulated run of the four-layer stack", formatter_class=fmt,
                       epilog=EXIT_EPILOG)
    r.add_argument("--config", default=None, help="YAML overlay on config/default.yaml (ROS 2 parameter layout; "
                   "docs/parameters.md lists every key with its range)")
    r.add_argument("--profile", default=None, metavar="NAME",
                   help="overlay config/profiles/NAME.yaml under --config (book: the monograph's algorithms)")
    r.add_argument("--scenario", default="circle", choices=SCENARIOS, help="reference path (config/scenarios/)")
    r.add_argument("--path", default=None, metavar="FILE",
                   help="follow this path instead of the scenario's segments: waypoints x, y[, speed] in YAML or CSV, "
                        "or BAG.mcap:TOPIC (a nav_msgs/Path); docs/planning.md")
    r.add_argument("--controller", default="mpc", choices=controller_names(), help="motion controller")
    r.add_argument("--terrain", default="gravel", choices=TERRAINS, help="soil and ground texture (config/terrains/)")
    r.add_argument("--localization", default="", choices=LOCALIZATION_METHODS,
                   help="pose estimate fed to the controller (default: the configuration's localiser.method: fused; vo-vc with --profile book)")
    r.add_argument("--transport", default="inproc", choices=transport_names(), help="message transport")
    r.add_argument("--slip-source", default="auto", choices=("auto", *SLIP_SOURCES),
                   help="slip given to the controller: vision (vo/vo-vc), radar (Doppler radar + encoders, (2.1)), "
                        "or oracle (true slip + noise, labelled oracle); auto: vision with vo/vo-vc, radar otherwise")
    r.add_argument("--duration", type=float, default=None,
                   help="simulated seconds, in (0, 36000], at least two evaluation periods (None: the plan + 2 s)")
    r.add_argument("--seed", type=int, default=0, help="random seed, in [0, 2^32)")
    r.add_argument("--initial-error", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("EX_M", "EY_M", "ETH_DEG"),
                   help="start the robot off the reference by this tracking error (2.9); |e_x|, |e_y| <= 1 m, |e_th| <= 90 deg")
    r.add_argument("--ground-camera-outage", action="append", default=None, metavar="START:END",
                   help="blank the ground camera from START to END s of simulation time (a covered lens; "
                        "plant.cameras.ground_outage_kind: covered|featureless); repeatable, 0 <= START < END; "
                        "sets plant.cameras.ground_outages")
    r.add_argument("--out", default="out/run", help=OUT_HELP)
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--record", default=None, metavar="BAG.mcap",
                   help="record every topic to a ROS 2 (rosbag2 MCAP) bag; written as BAG.mcap.part until the run ends")
    r.add_argument("--overwrite", action="store_true", help="--record may replace an existing bag")
    r.add_argument("--rate", type=float, default=1.0,
                   help="dds/rclpy only: sim time per wall second (refused in-process, which is not paced)")
    _foxglove_arg(r)
    r.set_defaults(func=cmd_run)


def _controller_choices() -> tuple[str, ...]:
    from fitorobot_nav.core.control.registry import controller_names

    return controller_names()


def _add_launch(sub: Any, fmt: type[argparse.HelpFormatter]) -> None:
    """The ``launch`` command's options."""
    from fitorobot_nav.runtime.api import transport_names

    la = sub.add_parser("launch", help="start the configured nodes, one process each, with their parameters",
                        epilog=EXIT_EPILOG, formatter_class=fmt)
    la.add_argument("--config", default=None, help="YAML overlay on config/default.yaml (ROS 2 parameter layout)")
    la.add_argument("--transport", default="dds", choices=transport_names(),
                    help="message transport: dds (Cyclone DDS, one process per node), rclpy (ROS 2), or inproc "
                         "(every node in this process)")
    la.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the plan + 2 s)")
    la.add_argument("--path", default=None, metavar="FILE", help="follow this path (YAML, CSV or BAG.mcap:TOPIC)")
    la.add_argument("--record", default=None, metavar="BAG.mcap", help="record every topic to an MCAP bag")
    la.add_argument("--out", default="out/launch", help=OUT_HELP + "; the node logs go to OUT/nodes/")
    la.add_argument("--seed", type=int, default=0, help="random seed, in [0, 2^32)")
    la.add_argument("--controller", default="mpc", choices=_controller_choices(), help="motion controller")
    la.add_argument("--overwrite", action="store_true", help="--record may replace an existing bag")
    la.add_argument("--rate", type=float, default=1.0, help="sim time per wall second")
    la.add_argument("--lease", type=float, default=1.0,
                    help="a node without a heartbeat for this long (sim s, in [0.1, 60]) is hung")
    la.add_argument("--on-hang", default="fail", choices=("fail", "wait"),
                    help="a hung node fails the run (fail: it is killed, the rest stopped) or is only reported")
    _foxglove_arg(la)
    la.set_defaults(func=cmd_launch)


def _add_node(sub: Any, fmt: type[argparse.HelpFormatter]) -> None:
    """The ``node`` command's options."""
    nd = sub.add_parser("node", help="start one node from its parameter file (used by launch)", add_help=False)
    nd.add_argument("node_args", nargs=argparse.REMAINDER)
    nd.set_defaults(func=cmd_node)


def _add_replay(sub: Any, fmt: type[argparse.HelpFormatter]) -> None:
    """The ``replay`` command's options."""
    from fitorobot_nav.nodes.localiser_node import LOCALIZATION_METHODS

    rp = sub.add_parser("replay", help="feed a recorded bag's sensors into the localiser (and controller) again",
                        formatter_class=fmt)
    rp.add_argument("bag", metavar="BAG.mcap")
    speed = rp.add_mutually_exclusive_group()
    speed.add_argument("--rate", type=float, default=1.0, help="playback speed factor on the wall clock")
    speed.add_argument("--fast", action="store_true", help="as fast as possible (the simulated clock follows the bag)")
    rp.add_argument("--localization", default=None, choices=LOCALIZATION_METHODS,
                    help="localiser method (None: the recorded run's)")
    rp.add_argument("--controller", action="store_true",
                    help="also feed the recorded /reference, /odom and /slip into the recorded run's controller")
    rp.add_argument("--out", default="out/replay", help=OUT_HELP)
    rp.add_argument("--quiet", action="store_true", help="no progress bar")
    rp.add_argument("--record", default=None, metavar="OUT.mcap",
                    help="record the replayed estimate (/replay/odom, /replay/slip; /cmd_vel with --controller) to a bag")
    rp.add_argument("--overwrite", action="store_true", help="--record may replace an existing bag")
    _foxglove_arg(rp, "serve the played and the replayed topics live")
    rp.set_defaults(func=cmd_replay)


def _add_experiment(sub: Any, fmt: type[argparse.HelpFormatter]) -> None:
    """The ``experiment`` command's options."""
    from fitorobot_nav.core.estimation.slip import SLIP_SOURCES

    e = sub.add_parser("experiment", help="reproduce one of the book's experiments", formatter_class=fmt,
                       epilog="Some experiments take their own options after the name: "
                              "vo-speed [--terrain T ...] [--speeds V ...] [--frames N].")
    e.add_argument("name", choices=tuple(EXPERIMENTS))
    e.add_argument("--out", default=None, help=OUT_HELP + " (default: out/NAME)")
    e.add_argument("--seed", type=int, default=0, help="first random seed, in [0, 2^32)")
    e.add_argument("--jobs", type=int, default=None,
                   help="worker processes for the independent runs, >= 1 (None: the number of cores); "
                        "results are identical to --jobs 1")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.add_argument("--config", default=None, help="YAML overlay on config/default.yaml (experiments that take one)")
    e.add_argument("--slip-source", default=None, choices=("auto", *SLIP_SOURCES),
                   help="slip source of the experiment's runs (default: the experiment's own; oracle is labelled)")
    e.add_argument("--profile", default=None, metavar="NAME",
                   help="overlay config/profiles/NAME.yaml on every run (book: the monograph's algorithms)")
    e.add_argument("--bag", default=None, metavar="PATH",
                   help="uncertainty only: identify W from a recorded bag (needs the MCAP reader of issue 9)")
    e.set_defaults(func=cmd_experiment)


def _add_bench(sub: Any, fmt: type[argparse.HelpFormatter]) -> None:
    """The ``bench`` command's options."""
    b = sub.add_parser("bench", help="time the per-step work and whole runs; writes bench.json", formatter_class=fmt)
    b.add_argument("--out", default="out/bench", help=OUT_HELP)
    b.add_argument("--quick", action="store_true", help="fewer repetitions (smoke test)")
    b.add_argument("--only", nargs="+", metavar="PROVIDER", default=None,
                   help="run only these providers (transport linear lmi mpc slip vo fused run cli experiment "
                        "sweep plant replay nav2 loop); default: all")
    b.set_defaults(func=cmd_bench)


def _add_design(sub: Any, fmt: type[argparse.HelpFormatter]) -> None:
    """The ``design`` command's options."""
    d = sub.add_parser("design", help="offline controller design", formatter_class=fmt,
                       epilog="Exit status: 0 a certified design; 2 bad parameters or no design (the diagnosis is "
                              "printed and written to design.json); 130 interrupted, 143 terminated (nothing written). "
                              "A design read from the cache says so ('cached': true; solve_time_s is the original "
                              "solve's).")
    d.add_argument("what", choices=("lmi", "tube-mpc", "tube-w"),
                   help="tube-w: identify the tube MPC's W as a bound from MPC runs (docs/mpc.md)")
    d.add_argument("--config", default=None, help="YAML overlay (lmi_controller / mpc_controller sections)")
    d.add_argument("--out", default="out/design", help=OUT_HELP)
    d.add_argument("--no-cache", action="store_true", help="solve again even if a cached design matches")
    d.add_argument("--scenarios", nargs="+", default=["circle", "u-shape"], help="tube-w: scenarios")
    d.add_argument("--terrains", nargs="+", default=["sand", "gravel", "grass", "pavement"], help="tube-w: terrains")
    d.add_argument("--seeds", type=int, default=2, help="tube-w: N seeds per scenario and terrain")
    d.add_argument("--first-seed", type=int, default=100, help="tube-w: seeds first..first+N-1 (apart from the "
                   "acceptance sweeps' 0..19)")
    d.add_argument("--margin", type=float, default=1.2, help="tube-w: W = margin x max |w|")
    d.set_defaults(func=cmd_design)


_COMMANDS = ("run", "launch", "node", "replay", "experiment", "sweep", "bench", "design")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole parser; with ``command`` (one of _COMMANDS) only that command's options are
    built, the others are placeholders: a command's options import what their choices list
    (``run``'s: app.launch and with it most of the stack, 0.5-1 s), which no other command
    needs to parse its own."""
    fmt = _HelpFormatter
    p = argparse.ArgumentParser(prog="fitorobot-nav", description="Slip-compensating navigation stack for tracked robots",
                                epilog="Errors in options or parameters exit with status 2 and a message. "
                                       "Ctrl-C exits with 130, SIGTERM with 143: an in-process command writes "
                                       "nothing then and leaves --out as it was; launch (and run on dds/rclpy) "
                                       "brakes the robot and keeps its summary, trajectory and node logs "
                                       "(beside a complete earlier output, as OUT.incomplete).",
                                formatter_class=fmt)
    sub = p.add_subparsers(dest="command", required=True)
    adders = (_add_run, _add_launch, _add_node, _add_replay, _add_experiment, _add_sweep, _add_bench, _add_design)
    for name, add in zip(_COMMANDS, adders):
        if command is None or command == name:
            add(sub, fmt)
        else:
            sub.add_parser(name, add_help=False)  # not the command given: never parsed
    return p


def _command_of(argv: Sequence[str] | None) -> str | None:
    """The command named on the command line (its first word), or None (build every command's
    options: the top-level help, an unknown command's error)."""
    words = list(sys.argv[1:] if argv is None else argv)
    return words[0] if words and words[0] in _COMMANDS else None


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that every ``with`` block cleans up on the way out: the
    output folder's temporary copy is removed and an experiment's worker processes are
    stopped (the default action would kill this process alone and leave both behind)."""


def _on_sigterm(signum: int, frame: object) -> None:
    raise Terminated()


def main(argv: Sequence[str] | None = None) -> int:
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    else:  # pragma: no cover - embedded in a thread: signals stay the host's
        previous = None
    try:
        return _main(argv)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _main(argv: Sequence[str] | None) -> int:
    args: argparse.Namespace | None = None
    try:
        from fitorobot_nav.core.control.errors import LmiDesignError, TubeDesignError

        parser = build_parser(_command_of(argv))
        args, extra = parser.parse_known_args(argv)
        if args.command == "node":  # every option is the node runner's own (--help included)
            args.node_args, extra = [*extra, *args.node_args], []
        if extra and args.command != "experiment":
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        args.extra = extra
        if getattr(args, "out", "") is None:
            args.out = f"out/{args.name}"
        if args.command == "design" and args.what == "tube-mpc":
            return cmd_design_tube_mpc(args)
        if args.command == "design" and args.what == "tube-w":
            return cmd_design_tube_w(args)
        return int(args.func(args))
    except KeyboardInterrupt as exc:
        # CPython marks a KeyboardInterrupt that leaves code run by exec/eval of a string (the
        # dataclass and message-checker factories at start-up) as unhandled, and at exit kills
        # the process with SIGINT (status -2 to a parent) even though it was handled here; the
        # next such exec clears the mark, so one empty exec keeps the exit status 130
        exec("pass")
        out = getattr(args, "out", None)
        where = f"; {Path(out).absolute()} left as it was" if out else ""
        what = "terminated" if isinstance(exc, Terminated) else "interrupted"
        print(f"fitorobot-nav: {what}: nothing written{where}", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    except TubeDesignError as exc:
        print(f"fitorobot-nav: error: tube MPC design failed: {exc} (status {exc.report.get('status')}; "
              "'fitorobot-nav design tube-mpc' writes the partial report to design.json)", file=sys.stderr)
        return 2
    except LmiDesignError as exc:
        print(f"fitorobot-nav: error: {exc} (run 'fitorobot-nav design lmi' with the same --config "
              "for the full diagnosis)", file=sys.stderr)
        return 2
    except ConfigError as exc:
        print(f"fitorobot-nav: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:
        if isinstance(exc, OSError):  # a missing file, a full disk while writing the output folder
            print(f"fitorobot-nav: error: {exc}{_cache_hint(exc)}", file=sys.stderr)
            return 2
        raise


def _cache_hint(exc: OSError) -> str:
    """A cache folder that cannot be written (an unwritable or read-only HOME): say where it
    comes from and how to move it."""
    from fitorobot_nav.app.launch import cache_dir

    try:
        cache = cache_dir().absolute()
        name = Path(os.fsdecode(exc.filename)).absolute() if exc.filename else None
    except (OSError, RuntimeError, TypeError):
        return ""
    if name is None or not (name == cache or cache in name.parents or name in cache.parents):
        return ""
    return (f" (the cache of offline designs and textures, {cache}, cannot be written: set FITOROBOT_NAV_CACHE "
            "to a writable folder)")


def command(argv: Sequence[str] | None = None) -> int:
    """The ``fitorobot-nav`` executable (and ``python -m fitorobot_nav``): :func:`main`, then a
    quick exit. Everything the command wrote is closed when main returns; the interpreter's
    last collection at exit would walk every object of a run (about 80 ms of the default
    command, more while the figure helpers share its pages), so they are frozen and freed by
    reference counting as the modules are torn down. Not after DDS or rclpy, whose
    participants are left to the collector to delete, so that peers see them leave."""
    import gc

    status = main(argv)
    if not any(m in sys.modules for m in ("fitorobot_nav.runtime.dds", "fitorobot_nav.runtime.rclpy_backend", "rclpy")):
        gc.freeze()
    return status


if __name__ == "__main__":
    raise SystemExit(command())
