"""``fitorobot-nav replay``: a recorded bag's sensor topics fed into the localiser again (and,
on request, the recorded reference and estimate into the controller), on the in-process
backend with the simulated clock driven by the bag's log times.

Exactness. The localiser is rebuilt from the parameters the bag records (method, initial
pose, VO and slip settings; it draws no random numbers). Every recorded message the replayed
nodes subscribe to is published at exactly its log time, in file order (= the order it was
delivered to every subscriber in the recorded run), before any timer due at that time
(in the recorded run the sensor-producing nodes run before the controller at equal times).
So the localiser sees the same messages in the same order at the same simulated times, and
its /odom and /slip come out bit for bit the same as the recorded ones; ``reproduction`` in
summary.json says whether they did. The new estimate's outputs are remapped under /replay.
"""

from __future__ import annotations

import bisect
import dataclasses
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from fitorobot_nav.bags import ros2
from fitorobot_nav.bags.mcap_format import PART_SUFFIX, BagReader, NotABag, RawMessage, ReadReport
from fitorobot_nav.bags.recorder import RUN_METADATA
from fitorobot_nav.params import ConfigError, from_mapping

REPLAY_NS = "/replay"
EXIT_DAMAGED = 3


@dataclass(frozen=True)
class ReplayOptions:
    bag: Path
    rate: float | None = 1.0  # wall-clock speed factor; None = as fast as possible
    out: Path | None = None
    localization: str | None = None  # default: the recorded run's method
    controller: bool = False
    quiet: bool = True
    record: Path | None = None  # record the replayed nodes' outputs (/replay/*, /cmd_vel) to this bag
    overwrite: bool = False  # ``record`` may replace an existing bag


@dataclass
class ReplayResult:
    summary: dict[str, Any]
    report: ReadReport
    estimates: list[tuple[int, bytes]]  # the new /odom: (log time ns, CDR)


class _Collector:
    """Keeps every message of some topics as (time ns, CDR bytes, message)."""

    def __init__(self, node: Any, topics: dict[str, type]) -> None:
        self.node = node
        self.got: dict[str, list[tuple[int, bytes, Any]]] = {t: [] for t in topics}
        for topic, cls in topics.items():
            node.create_subscription(cls, topic, partial(self._on, topic))

    def _on(self, topic: str, msg: Any) -> None:
        self.got[topic].append((round(self.node.now() * 1e9), ros2.encode(msg), msg))


def _params(cls: type, values: Any, where: str, ignored: list[str] | None = None) -> Any:
    """from_mapping on a recorded to_mapping. None values (an Optional parameter left at its
    default, e.g. a camera's cx) are dropped, as from_mapping range-checks them; parameters
    the code no longer has (a bag older than the code) are dropped and listed in ``ignored``."""
    import typing

    def strip(c: type, v: Any, prefix: str) -> Any:
        if not (dataclasses.is_dataclass(c) and isinstance(v, dict)):
            return v
        hints = typing.get_type_hints(c)
        names = {f.name for f in dataclasses.fields(c)}
        out = {}
        for k, x in v.items():
            if k not in names:
                if ignored is not None:
                    ignored.append(f"{prefix}{k}")
            elif x is not None:
                out[k] = strip(hints[k], x, f"{prefix}{k}.")
        return out

    return from_mapping(cls, strip(cls, values, f"{where}."), where=where)


def _stack_config(params: dict[str, Any], ignored: list[str]) -> Any:
    """The recorded run's StackConfig (node sections and the controllers' own sections)."""
    from fitorobot_nav.app.launch import StackConfig, parameter_sections
    from fitorobot_nav.core.control import registry
    from fitorobot_nav.core.control.registry import ControllerSection

    ctrl_sections = registry.sections()
    kwargs: dict[str, Any] = {}
    controllers: dict[str, Any] = {}
    for name, cls in parameter_sections().items():
        if name not in params:
            continue
        value = _params(cls, params[name], name, ignored)
        if name in ctrl_sections:
            controllers[name] = ControllerSection(value)
        else:
            kwargs[name] = value
    return StackConfig(**kwargs, controllers=controllers)


def _pose(msg: Any) -> np.ndarray:
    from fitorobot_nav.nodes.common import pose_of

    return pose_of(msg)


def _compare(recorded: list[tuple[int, bytes]], replayed: list[tuple[int, bytes, Any]], cls: type) -> dict[str, Any]:
    n = min(len(recorded), len(replayed))
    first = next((k for k in range(n) if recorded[k] != replayed[k][:2]), None)
    out: dict[str, Any] = {
        "recorded": len(recorded), "replayed": len(replayed), "compared": n,
        "identical": first is None and len(recorded) == len(replayed) and n > 0,
        "identical_prefix": first is None, "first_difference_index": first,
        "identical_messages": sum(recorded[k] == replayed[k][:2] for k in range(n)),
        "first_difference_time_s": None if first is None else recorded[first][0] / 1e9,
    }
    if cls.__name__ == "Odometry" and n:
        a = np.array([_pose(ros2.decode(cls, recorded[k][1])) for k in range(n)])
        b = np.array([_pose(replayed[k][2]) for k in range(n)])
        d = np.abs(a - b)
        out["max_abs_position_difference_m"] = float(np.max(np.hypot(d[:, 0], d[:, 1])))
        out["max_abs_heading_difference_rad"] = float(np.max(np.abs(np.angle(np.exp(1j * (a[:, 2] - b[:, 2]))))))
    return out


def _vs_truth(truth: list[tuple[int, np.ndarray]], est: list[tuple[int, np.ndarray]]) -> dict[str, Any]:
    """Each estimate against the latest recorded ground truth at or before its time."""
    from fitorobot_nav.core.metrics import localization_stats

    if not truth or not est:
        return {"samples": 0}
    tt = [t for t, _ in truth]
    pairs = [(truth[i][1], p) for t, p in est if (i := bisect.bisect_right(tt, t) - 1) >= 0]
    if not pairs:
        return {"samples": 0}
    true = np.array([a for a, _ in pairs])
    e = np.array([b for _, b in pairs])
    return {"samples": len(pairs), **localization_stats(true, e)}


def paced(events: Iterator[tuple[int, Callable[[], None]]], rate: float | None,
          clock: Callable[[], float] = time.perf_counter,
          sleep: Callable[[float], None] = time.sleep) -> Iterator[tuple[int, Callable[[], None]]]:
    """Hold each event back until its bag time, divided by ``rate``, has passed on the wall clock."""
    if rate is None:
        yield from events
        return
    wall0: float | None = None
    t0 = 0
    for t_ns, cb in events:
        if wall0 is None:
            wall0, t0 = clock(), t_ns
        delay = wall0 + (t_ns - t0) / 1e9 / rate - clock()
        if delay > 0:
            sleep(delay)
        yield t_ns, cb


@dataclass
class _Recorded:
    """What the bag's metadata says about the recorded run."""

    params: dict[str, Any]
    options: dict[str, Any]
    duration: float | None
    robot: Any
    localiser: Any  # LocaliserNodeParams as recorded
    ignored: list[str]


def _check_options(opts: ReplayOptions) -> None:
    from fitorobot_nav.nodes.localiser_node import LOCALIZATION_METHODS

    if opts.rate is not None and not (1e-3 <= opts.rate <= 1000.0):  # also rejects NaN
        raise ConfigError(f"--rate {opts.rate} out of range [0.001, 1000]")
    if opts.localization is not None and opts.localization not in LOCALIZATION_METHODS:
        raise ConfigError(f"--localization {opts.localization!r} is not one of: {', '.join(LOCALIZATION_METHODS)}")


def _recorded_run(opts: ReplayOptions, reader: BagReader) -> _Recorded:
    """The recorded run from the bag's metadata; ConfigError (one line) if it cannot be rebuilt."""
    from fitorobot_nav.core.models import RobotParams
    from fitorobot_nav.nodes.localiser_node import LocaliserNodeParams

    if reader.profile not in (None, ros2.PROFILE):
        raise ConfigError(f"bag {opts.bag} has MCAP profile {reader.profile!r}, not '{ros2.PROFILE}'")
    if RUN_METADATA not in reader.metadata:
        raise ConfigError(f"bag {opts.bag} has no '{RUN_METADATA}' metadata record (not recorded by "
                          "'fitorobot-nav run --record'): cannot rebuild the localiser's parameters"
                          + (f" [{reader.report.error}]" if reader.report.error else ""))
    ignored: list[str] = []
    try:  # metadata written by another tool, or edited: one line naming what is wrong
        params = reader.metadata_json(RUN_METADATA, "parameters")
        run_opts = reader.metadata_json(RUN_METADATA, "options") or {}
        duration = reader.metadata_json(RUN_METADATA, "duration_s")
        robot = _params(RobotParams, params["robot"], "robot", ignored)
        loc_params = _params(LocaliserNodeParams, params["localiser"], "localiser", ignored)
        if not isinstance(run_opts, dict) or not (duration is None or isinstance(duration, (int, float))):
            raise TypeError("'options' must be a mapping and 'duration_s' a number")
    except (ValueError, KeyError, TypeError) as exc:
        what = f"missing key {exc}" if isinstance(exc, KeyError) else str(exc)
        raise ConfigError(f"bag {opts.bag}: its '{RUN_METADATA}' metadata cannot rebuild the recorded run "
                          f"({' '.join(what.split())})") from None
    return _Recorded(params, run_opts, duration, robot, loc_params, ignored)


class _Player:
    """The replayed nodes on an in-process bus and the bag's messages fed to them at their
    log times; counts what was played, what could not be decoded and why."""

    def __init__(self, opts: ReplayOptions, rec: _Recorded) -> None:
        import fitorobot_msgs_py as fm
        from fitorobot_nav.nodes.localiser_node import LocaliserNode
        from fitorobot_nav.runtime.inproc import InProcTransport

        self.fm = fm
        self.method = opts.localization or rec.localiser.method
        # another method than the recorded one takes its own default slip source (a recorded
        # "vision" does not exist without cameras)
        slip_source = rec.localiser.slip_source if self.method == rec.localiser.method else "auto"
        self.loc_params = dataclasses.replace(
            rec.localiser, method=self.method, slip_source=slip_source, odom_topic=f"{REPLAY_NS}/odom",
            slip_topic=f"{REPLAY_NS}/slip", diagnostics_topic=f"{REPLAY_NS}/localiser/diagnostics")
        self.bus = InProcTransport(clock_rate_hz=0)
        self.player = self.bus.create_node("player")
        self.loc = LocaliserNode(self.bus.create_node("localiser"), self.loc_params, rec.robot)
        watch: dict[str, type] = {self.loc_params.odom_topic: fm.Odometry, self.loc_params.slip_topic: fm.SlipEstimate}
        if opts.controller:
            self._add_controller(rec)
            watch["/cmd_vel"] = fm.Twist
        self.collector = _Collector(self.bus.create_node("replay_collector"), watch)
        published = self.bus.published_topics()
        self.play = {t for t in self.bus.subscribed_topics() if t not in published}
        self.pubs: dict[str, Any] = {}
        self.classes: dict[str, type | None] = {}
        self.recorded: dict[str, list[tuple[int, bytes]]] = {"/odom": [], "/slip": [], "/cmd_vel": []}
        self.truth: list[tuple[int, np.ndarray]] = []
        self.played: dict[str, int] = {}
        self.undecodable: dict[str, int] = {}
        self.wrong_schema: dict[str, str] = {}  # topic -> the bag's schema, where it is not the type the nodes take
        self.recording: dict[str, Any] | None = None

    def _add_controller(self, rec: _Recorded) -> None:
        from fitorobot_nav.app.launch import build_controller, load_trajectory
        from fitorobot_nav.nodes.controller_node import ControllerNode

        cfg = _stack_config(rec.params, rec.ignored)
        trajectory = load_trajectory(rec.options.get("scenario", "circle"), rec.robot, cfg.planner.grid_dt)
        ctrl = build_controller(rec.options.get("controller", "fl"), cfg, trajectory)
        ControllerNode(self.bus.create_node("controller"), cfg.controller, rec.robot, ctrl)

    def deliver(self, topic: str, pub: Any, cls: type, data: bytes) -> None:
        try:
            msg = ros2.decode(cls, data)
        except self.fm.CdrError:  # a payload that is not its schema's CDR (CRCs were intact)
            self.undecodable[topic] = self.undecodable.get(topic, 0) + 1
            self.played[topic] -= 1  # counted as delivered when it was queued
            return
        pub.publish(msg)

    def _class(self, topic: str, schema: str, encoding: str = ros2.SCHEMA_ENCODING,
               text: bytes | None = None) -> type | None:
        """The class to publish ``topic`` with: the bag's schema if it is the type the replayed
        nodes take, by name and by definition text (None, and noted, if not)."""
        if topic not in self.classes:
            cls = ros2.message_class(schema)
            want = self.bus.topic_type(topic)
            why = None if cls is None or cls is not want or text is None else ros2.schema_mismatch(cls, encoding, text)
            if cls is not None and cls is want and why is None:
                self.pubs[topic] = self.player.create_publisher(cls, topic)
            else:
                cls = None
                self.wrong_schema[topic] = (f"{schema!r}: {why}" if why is not None else
                                            f"{schema!r}, expected '{self.fm.ros_type_name(want)}'" if want else schema)
            self.classes[topic] = cls
        return self.classes[topic]

    def events(self, reader: BagReader) -> Iterator[tuple[int, Callable[[], None]]]:
        for m in reader.messages():
            if m.topic in self.recorded:
                self.recorded[m.topic].append((m.log_time_ns, m.data))
            if m.topic == "/ground_truth/odom":
                self.truth.append((m.log_time_ns, _pose(ros2.decode(self.fm.Odometry, m.data))))
            if m.topic not in self.play:
                continue
            cls = self._class(m.topic, m.schema_name, m.schema_encoding, m.schema_data)
            if cls is None:
                self.undecodable[m.topic] = self.undecodable.get(m.topic, 0) + 1
                continue
            self.played[m.topic] = self.played.get(m.topic, 0) + 1
            yield m.log_time_ns, partial(self.deliver, m.topic, self.pubs[m.topic], cls, m.data)


def _start_recorder(opts: ReplayOptions, pl: _Player, rec: _Recorded) -> Any:
    """``--record``: a recorder on the replay's bus, on what the replayed nodes publish (the new
    estimate under /replay, and /cmd_vel with --controller), on the bag's clock; so a replay can
    be compared with other tools. None without --record."""
    if opts.record is None:
        return None
    from fitorobot_nav.bags import start_recording
    from fitorobot_nav.bags.paths import check_record_path

    path = check_record_path(opts.record, opts.out, overwrite=opts.overwrite)
    if path.resolve() == opts.bag.resolve():
        raise ConfigError(f"--record {opts.record}: is the bag being replayed")
    info = {"options": rec.options, "duration_s": rec.duration, "parameters": rec.params,
            "replay": {"of": str(opts.bag), "localization_method": pl.method, "controller": bool(opts.controller)}}
    return start_recording(pl.bus, path, run_info=info)


def replay(opts: ReplayOptions, progress: Callable[[float, float], None] | None = None,
           bus_hooks: Sequence[Callable[[Any], Any]] = ()) -> ReplayResult:
    """Replay ``opts.bag``: check it, play it through the rebuilt nodes, compare (module doc).
    ``bus_hooks`` get the replay's bus once its nodes are built and the played topics chosen (the
    Foxglove view: it only subscribes, so nothing else changes)."""
    _check_options(opts)
    try:
        reader = BagReader(opts.bag).scan_head()
    except NotABag as exc:
        raise ConfigError(str(exc)) from None
    rec = _recorded_run(opts, reader)
    pl = _Player(opts, rec)
    for hook in bus_hooks:
        hook(pl.bus)
    in_bag = reader.channel_topics()
    if in_bag is not None and not pl.play & in_bag:
        raise ConfigError(f"bag {opts.bag} has none of the topics the replayed nodes need "
                          f"({', '.join(sorted(pl.play))}); it has: {', '.join(sorted(in_bag)) or 'no channels'}")
    recorder = _start_recorder(opts, pl, rec)
    total = float(rec.duration or 0.0)
    wall0 = time.perf_counter()
    try:
        pl.bus.run_events(paced(pl.events(reader), opts.rate), (lambda t: progress(t, total)) if progress and total else None)
    except BaseException as exc:
        if recorder is not None:
            recorder.abort(f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__)
        raise
    wall = time.perf_counter() - wall0
    if recorder is not None:
        pl.recording = {"path": str(recorder.close()), "messages": recorder.messages, "topics": sorted(recorder.topics)}
    if progress and total:
        progress(total, total)
    pl.played = {t: n for t, n in pl.played.items() if n > 0}
    if not pl.played and not pl.undecodable:
        raise ConfigError(f"bag {opts.bag}: nothing to replay: none of the topics the replayed nodes need "
                          f"({', '.join(sorted(pl.play))}) has a message")
    est = pl.collector.got[pl.loc_params.odom_topic]
    summary = _summary(opts, rec, pl, reader.report, wall)
    return ReplayResult(summary=summary, report=reader.report, estimates=[(t, d) for t, d, _ in est])


def _summary(opts: ReplayOptions, rec: _Recorded, pl: _Player, rep: ReadReport, wall: float) -> dict[str, Any]:
    fm = pl.fm
    est = pl.collector.got[pl.loc_params.odom_topic]
    first, last = rep.first_log_time_ns, rep.last_log_time_ns
    sim = 0.0 if first is None or last is None else (last - first) / 1e9
    n_played = sum(pl.played.values())
    reproduction: dict[str, Any] = {}
    if pl.method == rec.options.get("localization", pl.method):
        reproduction["odom"] = _compare(pl.recorded["/odom"], est, fm.Odometry)
        reproduction["slip"] = _compare(pl.recorded["/slip"], pl.collector.got[pl.loc_params.slip_topic], fm.SlipEstimate)
    if opts.controller:
        reproduction["cmd_vel"] = _compare(pl.recorded["/cmd_vel"], pl.collector.got["/cmd_vel"], fm.Twist)
    recorded_est = [(t, _pose(ros2.decode(fm.Odometry, d))) for t, d in pl.recorded["/odom"]]
    return {
        # a .part bag is the recording of a run that did not end cleanly (failed, interrupted)
        "bag": {**rep.to_dict(), "recording_complete": not opts.bag.name.endswith(PART_SUFFIX)},
        "recorded_run": {**{k: rec.options.get(k) for k in ("scenario", "controller", "terrain", "localization", "seed",
                                                              "transport")}, "duration_s": rec.duration},
        "replay": {
            "transport": "inproc", "localization_method": pl.method, "controller": bool(opts.controller),
            "rate": "fast" if opts.rate is None else opts.rate,
            "played_topics": dict(sorted(pl.played.items())), "messages_read": rep.messages_read,
            "undecodable_messages": dict(sorted(pl.undecodable.items())),
            "wrong_schema": dict(sorted(pl.wrong_schema.items())),
            "missing_topics": sorted(pl.play - set(pl.played) - set(pl.undecodable)),
            "messages_played": n_played, "sim_time_s": sim, "wall_time_s": wall,
            "messages_per_s": rep.messages_read / wall if wall > 0 else None,  # read from the bag
            "played_messages_per_s": n_played / wall if wall > 0 else None,
            "sim_s_per_wall_s": sim / wall if wall > 0 else None,
        },
        # the new estimate against the recorded ground truth (evaluation only: the localiser never sees it)
        "localization": {"method": pl.method, **_vs_truth(pl.truth, [(t, _pose(m)) for t, _, m in est])},
        "recorded_localization": {"method": rec.options.get("localization"), **_vs_truth(pl.truth, recorded_est)},
        "reproduction": reproduction,
        "vision": ({"frames": pl.loc.frames, "lost_frames": pl.loc.lost_frames} if pl.loc.vision else {}),
        # recorded parameters this code does not have any more (the bag is older than the code)
        "ignored_parameters": sorted(set(rec.ignored)),
        **({"recording": pl.recording} if pl.recording is not None else {}),
    }


def replay_main(opts: ReplayOptions, bus_hooks: Sequence[Callable[[Any], Any]] = ()) -> int:
    """The CLI command: replay, write summary.json, print the result; exit status 3 if the bag is damaged."""
    from fitorobot_nav.reporting.output import OutputFolder, write_json

    progress = None
    with OutputFolder(opts.out or Path("out/replay")) as folder:  # the same folder rules as run
        if not opts.quiet:
            from fitorobot_nav.reporting.progress import progress_bar

            progress = progress_bar(f"replay {opts.bag.name}")
        res = replay(opts, progress, bus_hooks)
        s = res.summary
        with folder.writing("summary.json") as path:
            write_json(path, s)
        out = folder.commit()
    r, loc = s["replay"], s["localization"]
    print(f"  bag                                  {res.report.describe()}")
    print(f"  replayed                             {r['messages_played']} messages on {len(r['played_topics'])} topics, "
          f"{r['sim_time_s']:.2f} sim s in {r['wall_time_s']:.2f} s wall "
          f"({r['sim_s_per_wall_s'] or 0:.1f} sim s / s, {r['messages_per_s'] or 0:.0f} msg/s, rate {r['rate']})")
    if loc.get("samples"):
        print(f"  localisation ({loc['method']}) vs recorded truth  mean {loc['mean_position_error_m']:.4f} m, "
              f"final {loc['final_position_error_m']:.4f} m, heading {loc['mean_abs_heading_error_deg']:.3f} deg")
    for topic, c in s["reproduction"].items():
        verdict = "identical" if c["identical"] else (
            f"identical for the first {c['compared']} (recorded {c['recorded']}, replayed {c['replayed']})"
            if c["identical_prefix"] else f"DIFFERENT from message {c['first_difference_index']} "
                                         f"(t = {c['first_difference_time_s']:.3f} s; {c['identical_messages']} of "
                                         f"{c['compared']} identical)")
        print(f"  {'/' + topic + ' vs recorded':<37}{verdict}")
    if s["ignored_parameters"]:
        print(f"  ignored recorded parameters          {', '.join(s['ignored_parameters'])} (not in this version)")
    print(f"  wrote {out / 'summary.json'}")
    if "recording" in s:
        print(f"  recorded {s['recording']['messages']} messages on {', '.join(s['recording']['topics'])} "
              f"to {s['recording']['path']}")
    code = 0
    for problem in replay_problems(s):
        print(f"fitorobot-nav: error: {problem}", file=sys.stderr)
        code = EXIT_DAMAGED
    return code


def replay_problems(s: dict[str, Any]) -> list[str]:
    """Why a finished replay is not a full reproduction (each an error line; exit status 3):
    a damaged or incomplete bag, undecodable messages or wrong schemas, a recorded output the
    replay did not reproduce in full (e.g. a topic it needs is missing from the bag)."""
    out: list[str] = []
    bag, r = s["bag"], s["replay"]
    if not bag["complete"]:
        out.append(bag["message"])
    if not bag["recording_complete"]:
        out.append(f"{bag['path']} is an incomplete recording (the .part name: the run did not end cleanly); "
                   f"replayed up to t = {bag['last_log_time_s'] or 0.0:.3f} s")
    for topic, n in r["undecodable_messages"].items():
        why = f" (schema {r['wrong_schema'][topic]})" if topic in r["wrong_schema"] else " (not valid CDR)"
        out.append(f"{n} messages on {topic} could not be decoded{why}: not replayed")
    missing = f" (missing from the bag: {', '.join(r['missing_topics'])})" if r["missing_topics"] else ""
    if r["missing_topics"]:  # the method's inputs are not all there: its result is no replay of it
        out.append(f"the bag has no messages on {', '.join(r['missing_topics'])}, which the replayed localiser "
                   f"({r['localization_method']}) needs: its result is not a replay of {r['localization_method']}")
    for topic, c in s["reproduction"].items():
        if c["recorded"] > 0 and c["replayed"] < c["recorded"]:
            out.append(f"/{topic}: replayed {c['replayed']} of the {c['recorded']} recorded messages{missing}")
    return out


def read_all(path: Path | str) -> tuple[list[RawMessage], ReadReport]:
    """Every message that can be read, and the report (for tools and tests)."""
    reader = BagReader(path)
    msgs = list(reader.messages())
    return msgs, reader.report


__all__ = ["ReplayOptions", "ReplayResult", "read_all", "replay", "replay_main"]
