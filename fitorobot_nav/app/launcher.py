"""One process per node: the node runner, the process supervisor and the shared sim clock.

- :func:`node_main` (``fitorobot-nav node KIND --name NAME --params-file FILE``) starts one
  node from its name and its ROS 2 parameter file on a backend (dds or rclpy), beats on
  /heartbeat, spins it until SIGINT/SIGTERM (or until the launcher disappears), then closes
  it cleanly.
- :class:`Launch` (:func:`run_graph`) starts every node of a graph as a process with its
  parameter file, prefixes their logs with the node name, waits until every node has
  reported on /node_status, then publishes /clock (use_sim_time) at ``rate`` x real time
  until the duration. Supervision (:mod:`fitorobot_nav.runtime.supervision`): a node
  process that exits, a node that stops beating for a lease, a second writer on a
  single-writer topic or another run on the domain fails the run; the clock keeps running
  for the track loops' command timeout (they brake; the plant's drivers brake on a stale
  /track_effort too), then the others are shut down. Ctrl-C stops everything cleanly
  (status interrupted). The outcome is a typed :class:`Outcome`.
"""

from __future__ import annotations

import argparse
import faulthandler
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fitorobot_nav.app.plan import LaunchSettings, RunPlan
from fitorobot_nav.exitcodes import EXIT_FAILED, STATUS_EXIT
from fitorobot_nav.runtime.api import QoS, make_process_transport
from fitorobot_nav.runtime.supervision import (
    HEARTBEAT_TOPIC,
    Liveness,
    WriterWatch,
    describe_duplicates,
)

CLOCK_STEP_S = 0.01
READY_TIMEOUT_S = 180.0
MATCH_TIMEOUT_S = 10.0  # the recorder's and the live view's readers matched to the graph's writers
STOP_TIMEOUT_S = 15.0
STOP_DUMP_MARGIN_S = 3.0  # a node still stopping this long before the kill logs its threads' stacks
#: after a failure the clock runs for the track loops' command timeout plus this [sim s]
DRAIN_AFTER_TIMEOUT_S = 1.0
#: after Ctrl-C or SIGTERM the clock runs for the command timeout plus this [sim s]: the brake
#: from full speed (the plant's track dynamics, tau 0.25 s, and its drivers) to below 0.05 m/s
BRAKE_AFTER_TIMEOUT_S = 1.5
#: the node runner's heartbeat period [s], written into each node's parameter file by the launcher
HEARTBEAT_PARAMETER = "heartbeat_period_s"
#: a node on sim time says so when no /clock has come for this long [wall s]
CLOCK_WAIT_NOTICE_S = 5.0


# ---------------------------------------------------------------------- parameter files

def write_parameter_file(path: Path | str, name: str, parameters: Mapping[str, Any], ros: bool = False) -> Path:
    """Write ``{name: {ros__parameters: parameters}}`` (the ROS 2 --params-file layout).

    ``ros=True``: leave out None values and empty lists, which ROS 2 parameters cannot
    hold (the node factories take the defaults for missing keys)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {name: {"ros__parameters": _plain(parameters, ros)}}
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def _plain(v: Any, ros: bool = False) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _plain(x, ros) for k, x in v.items()
                if not (ros and (x is None or (isinstance(x, (list, tuple)) and len(x) == 0)))}
    if isinstance(v, (list, tuple)):
        return [_plain(x, ros) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def load_parameter_file(path: Path | str, name: str | None = None) -> dict[str, Any]:
    """The ros__parameters of ``name`` (or of '/**', or of the only section) in a parameter file."""
    from fitorobot_nav.params import ConfigError, load_yaml

    try:
        data = load_yaml(Path(path).read_text(encoding="utf-8")) or {}
    except FileNotFoundError:
        raise ConfigError(f"parameter file {path} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"parameter file {path} is a directory") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"parameter file {path} cannot be read: {exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"parameter file {path} is not valid YAML: {' '.join(str(exc).split())}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"parameter file {path} must map node names to {{ros__parameters: ...}}")
    # no fallback to "the only section": a file for another node must not run this one on defaults
    keys = [k for k in (name, f"/{name}" if name else None, "/**") if k is not None and k in data]
    if not keys and name is None and len(data) == 1:
        keys = list(data)
    if not keys:
        raise ConfigError(f"parameter file {path} has no section for node {name!r} (has: {', '.join(map(str, data))})")
    section = data[keys[0]]
    if not isinstance(section, dict) or set(section) - {"ros__parameters"}:
        raise ConfigError(f"parameter file {path}: section {keys[0]!r} must be {{ros__parameters: {{...}}}}")
    return dict(section.get("ros__parameters") or {})


# ---------------------------------------------------------------------- one node, one process

def node_main(argv: Sequence[str] | None = None) -> int:
    """``fitorobot-nav node``: one node in this process until SIGINT/SIGTERM (exit 0), or exit 2
    on a bad parameter file (one line, from the caller's ConfigError handler)."""
    from fitorobot_nav.nodes.registry import node_factory, node_kinds

    p = argparse.ArgumentParser(prog="fitorobot-nav node", description="start one node from its parameter file",
                                epilog="Exit status: 0 stopped cleanly (SIGINT/SIGTERM); 2 bad parameter file "
                                       "or environment; 1 the node failed.")
    p.add_argument("kind", choices=node_kinds())
    p.add_argument("--name", default=None, help="node name (default: the kind)")
    p.add_argument("--params-file", default=None, help="ROS 2 parameter file ({name: {ros__parameters: ...}})")
    p.add_argument("--transport", default="dds", choices=("dds", "rclpy"))
    args = p.parse_args(argv)
    name = args.name or args.kind
    params = load_parameter_file(args.params_file, name) if args.params_file else {}
    beat = params.pop(HEARTBEAT_PARAMETER, None)
    transport = make_process_transport(args.transport, use_sim_time=bool(params.get("use_sim_time", False)))
    node = transport.create_node(name, params)
    services = getattr(node, "parameter_services", None)
    if beat is not None and services is not None:  # in the node's parameter file: listed like the rest
        services.declare(HEARTBEAT_PARAMETER, float(beat))
    stop = transport.stop

    def on_signal(signum: int, frame: Any) -> None:
        # a stop slower than the launcher allows leaves every thread's stack in the node's log
        # before the launcher kills it (CI once killed an rclpy plant after 15 s)
        faulthandler.dump_traceback_later(STOP_TIMEOUT_S - STOP_DUMP_MARGIN_S, exit=False)
        stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    threading.Thread(target=_node_watchdog, args=(transport, name, os.getppid()), daemon=True).start()
    obj = node_factory(args.kind)(node)
    if beat is not None:
        _start_heartbeat(node, float(beat))
    print(f"node {name} ({args.kind}) up on {args.transport}, pid {os.getpid()}", file=sys.stderr, flush=True)
    try:
        transport.spin()
    finally:
        close = getattr(obj, "close", None)
        if close is not None:
            close()
        node.destroy()
        transport.shutdown()
    print(f"node {name} shut down cleanly", file=sys.stderr, flush=True)
    return 0


NODE_TRANSPORTS_ENV = "FITOROBOT_NAV_NODE_TRANSPORTS"


def node_transports(env: Mapping[str, str], names: Sequence[str]) -> dict[str, str]:
    """A mixed launch: ``FITOROBOT_NAV_NODE_TRANSPORTS=plant=rclpy,controller=rclpy`` runs those
    nodes on another backend than ``--transport`` (dds and rclpy share the wire: ROS 2 DDS)."""
    from fitorobot_nav.params import ConfigError

    out: dict[str, str] = {}
    for item in filter(None, (x.strip() for x in env.get(NODE_TRANSPORTS_ENV, "").split(","))):
        name, _, kind = item.partition("=")
        if name not in names:
            raise ConfigError(f"{NODE_TRANSPORTS_ENV}: node {name!r} is not in the graph (allowed: {', '.join(names)})")
        if kind not in ("dds", "rclpy"):
            raise ConfigError(f"{NODE_TRANSPORTS_ENV}: {name}={kind!r} is not a process backend (allowed: dds, rclpy)")
        out[name] = kind
    return out


def _start_heartbeat(node: Any, period_s: float) -> None:
    """A NodeStatus (name, pid) on /heartbeat every ``period_s`` of the node's clock, from the
    node's own executor: a stopped process or a stuck callback stops it."""
    from fitorobot_msgs_py import Header, NodeStatus, time_from_sec

    pub = node.create_publisher(NodeStatus, HEARTBEAT_TOPIC, QoS(depth=1))
    pid = float(os.getpid())

    def tick() -> None:
        pub.publish(NodeStatus(header=Header(stamp=time_from_sec(node.now()), frame_id=""), node=node.name,
                               rejected_messages=0, keys=["pid"], values=[pid]))

    node.create_timer(period_s, tick)


def _node_watchdog(transport: Any, name: str, parent: int) -> None:
    """Stop when the launcher dies; say so when a sim-time node gets no /clock."""
    t0 = time.monotonic()
    notice = CLOCK_WAIT_NOTICE_S
    while not transport.stopped:
        if os.getppid() != parent:
            transport.stop()
            return
        waited = time.monotonic() - t0
        if getattr(transport, "use_sim_time", False) and not getattr(transport, "clock_seen", True) and waited > notice:
            print(f"node {name}: use_sim_time is set and no /clock has arrived in {waited:.0f} s "
                  f"(ROS_DOMAIN_ID={getattr(transport, 'domain_id', '?')}); waiting for a launcher or "
                  "'ros2 bag play --clock' to publish it", file=sys.stderr, flush=True)
            notice *= 6
        time.sleep(0.5)


# ---------------------------------------------------------------------- supervision

@dataclass
class _Child:
    name: str
    kind: str
    proc: subprocess.Popen
    log: Path
    threads: list[threading.Thread] = field(default_factory=list)
    reported: bool = False


@dataclass
class Outcome:
    """What a launch came to. ``status``: ok (every node ran to the end and stopped cleanly),
    failed (``reasons``: a node died, hung, was duplicated...) or interrupted (Ctrl-C); the
    evaluation's ``results`` decide between ok and degraded afterwards. ``sim_time_s`` is the
    clock's last value, the true length of the run."""

    status: str = "failed"
    reasons: list[str] = field(default_factory=list)
    results: dict[str, Any] | None = None
    table: dict[str, np.ndarray] | None = None
    wall_time_s: float = 0.0
    sim_time_s: float = 0.0
    dead: list[str] = field(default_factory=list)
    hung: list[str] = field(default_factory=list)
    braking_at: float | None = None
    recording: dict[str, Any] | None = None
    max_heartbeat_gap_s: dict[str, float] = field(default_factory=dict)  # per node, on the launcher's clock
    #: nodes found hung and left running (--on-hang wait): node, when, and how long it stayed silent
    hangs: list[dict[str, Any]] = field(default_factory=list)

    @property
    def returncode(self) -> int:
        return STATUS_EXIT.get(self.status, EXIT_FAILED)

    @property
    def message(self) -> str:
        return "; ".join(self.reasons)


def _pump(stream: Any, name: str, log: Path, echo: Callable[[str], None]) -> None:
    with open(log, "a", encoding="utf-8") as f:
        for raw in iter(stream.readline, b""):
            line = raw.decode("utf-8", "replace").rstrip("\n")
            f.write(line + "\n")
            f.flush()
            echo(f"[{name}] {line}")
    stream.close()


class Supervisor:
    """The node processes: started with their parameter files, logs pumped, stopped."""

    def __init__(self, graph: Any, transport: str, work_dir: Path, echo: Callable[[str], None],
                 heartbeat_s: float | None = None) -> None:
        self.graph, self.transport, self.work_dir, self.echo = graph, transport, work_dir, echo
        self.heartbeat_s = heartbeat_s
        self.children: dict[str, _Child] = {}

    def log_name(self, c: _Child) -> str:
        """The log's path relative to the output folder (its final place is only known at the end)."""
        return f"{self.work_dir.name}/{c.log.name}"

    def start(self) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        per_node = node_transports(os.environ, [spec.name for spec in self.graph.nodes])
        for spec in self.graph.nodes:
            params = dict(spec.parameters)
            if self.heartbeat_s is not None:
                params[HEARTBEAT_PARAMETER] = self.heartbeat_s
            pfile = write_parameter_file(self.work_dir / f"{spec.name}.yaml", spec.name, params)
            log = self.work_dir / f"{spec.name}.log"
            log.write_text("", encoding="utf-8")
            cmd = [sys.executable, "-m", "fitorobot_nav", "node", spec.kind, "--name", spec.name,
                   "--params-file", str(pfile), "--transport", per_node.get(spec.name, self.transport)]
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                                    start_new_session=True)  # Ctrl-C reaches the launcher only
            child = _Child(spec.name, spec.kind, proc, log)
            t = threading.Thread(target=_pump, args=(proc.stdout, spec.name, log, self.echo), daemon=True)
            t.start()
            child.threads.append(t)
            self.children[spec.name] = child
            self.echo(f"[launcher] started {spec.name} ({spec.kind}), pid {proc.pid}")

    def dead(self) -> list[_Child]:
        out = []
        for c in self.children.values():
            if not c.reported and c.proc.poll() is not None:
                c.reported = True
                out.append(c)
        return out

    def kill(self, name: str) -> None:
        """A hung node is treated as dead: SIGKILL works on a stopped process too."""
        c = self.children[name]
        c.reported = True
        if c.proc.poll() is None:
            c.proc.kill()

    def resume(self, name: str) -> None:
        """SIGCONT (a stopped process runs on; a running one is not affected)."""
        c = self.children[name]
        if c.proc.poll() is None:
            c.proc.send_signal(signal.SIGCONT)

    def stop(self, names: Sequence[str] | None = None, started: Collection[str] | None = None,
             signum: int | None = None) -> None:
        """SIGINT to the nodes that are up (they close cleanly); SIGTERM to those still
        starting (``started`` excludes them), which CPython would otherwise answer with a
        KeyboardInterrupt traceback from inside an import; ``signum``: this signal to all."""
        chosen = [self.children[n] for n in (names if names is not None else list(self.children))]
        for c in chosen:
            if c.proc.poll() is None:
                c.proc.send_signal(signum if signum is not None else
                                   signal.SIGINT if started is None or c.name in started else signal.SIGTERM)
        limit = time.monotonic() + STOP_TIMEOUT_S
        for c in chosen:
            try:
                c.proc.wait(timeout=max(0.1, limit - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.echo(f"[launcher] {c.name} did not stop in {STOP_TIMEOUT_S:.0f} s: killed")
                c.proc.kill()
                c.proc.wait()
            for t in c.threads:
                t.join(timeout=2.0)


class Launch:
    """One multi-process run as a small state machine: :meth:`start` (processes up, every
    node reported), :meth:`run` (the clock, supervised), :meth:`drain` (the last ticks, the
    recording closed or kept as ``.part``, every node stopped), :meth:`report` (the results
    read, the typed :class:`Outcome`). :meth:`execute` runs the four in order."""

    def __init__(self, graph: Any, transport: str, work_dir: Path, settings: LaunchSettings | None = None,
                 record: str | Path | None = None, progress: Callable[[float, float], None] | None = None,
                 echo: Callable[[str], None] | None = None, run_info: Mapping[str, Any] | None = None,
                 bus_hooks: Sequence[Callable[[Any], Any]] = ()) -> None:
        settings = settings if settings is not None else LaunchSettings()
        self.graph, self.transport, self.work_dir, self.settings = graph, transport, work_dir, settings
        self.bus_hooks = tuple(bus_hooks)  # called with the launcher's transport once the nodes are up
        self.record, self.progress, self.run_info = record, progress, run_info
        self._echo = echo or (lambda s: print(s, file=sys.stderr, flush=True))
        self._lock = threading.Lock()
        self.names = [s.name for s in graph.nodes]
        self.outcome = Outcome()
        self.ready: dict[str, float] = {}
        self.braking: list[float] = []
        self.foreign: list[str] = []
        self.interrupted = threading.Event()
        self.signals: list[int] = []  # SIGINT / SIGTERM received, in order
        self.stopping: list[str] = []  # nodes stopped ahead of the rest (the brake window of a stop)
        self.liveness = Liveness(tuple(self.names), settings.lease_s)
        self.writers = WriterWatch()
        self.t_ns = 0
        self.stop_at_ns = round(graph.duration * 1e9)
        self.failed_at: float | None = None
        self.recorder: Any = None
        self.sup = Supervisor(graph, transport, work_dir, self.say, self.liveness.period_s)
        self.bus: Any = None

    def say(self, line: str) -> None:
        with self._lock:
            self._echo(line)

    # ------------------------------------------------------------------ phases

    def execute(self) -> Outcome:
        self.work_dir.mkdir(parents=True, exist_ok=True)
        out_file = self._output_file()
        if out_file is not None and out_file.exists():
            out_file.unlink()
        old = signal.signal(signal.SIGINT, self._on_sigint)
        old_term = signal.signal(signal.SIGTERM, self._on_sigint)  # SIGTERM as Ctrl-C: the outputs are kept
        try:
            self._connect()
            if self.start():
                self.run()
            self.drain()
        finally:
            signal.signal(signal.SIGINT, old)
            signal.signal(signal.SIGTERM, old_term)
            self._close()
        return self.report()

    def start(self) -> bool:
        """Start every node and wait until each has reported on /node_status."""
        self.sup.start()
        limit = time.monotonic() + READY_TIMEOUT_S
        while set(self.names) - set(self.ready):
            self.bus.spin_once(0.1)
            reason = self._startup_failure(limit)
            if reason is not None:
                self._fail(reason, interrupted=self.interrupted.is_set())
                if self.interrupted.is_set():
                    self._stop_status()
                return False
        settle = time.monotonic() + 2.0  # let every pair of endpoints discover each other
        while time.monotonic() < settle:
            self.bus.spin_once(0.05)
        if self.record is not None:
            # log times on the simulated clock the launcher drives (as record --use-sim-time)
            self.recorder = _start_recorder(self.bus, self.record, self.run_info, self.say, lambda: self.t_ns)
        for hook in self.bus_hooks:  # e.g. the Foxglove view, on the discovered graph
            _call_hook(hook, self.bus, lambda: self.t_ns)
        wait_matched = getattr(self.bus, "wait_matched", None)
        if callable(wait_matched) and (self.recorder is not None or self.bus_hooks):
            # their readers were made after the settle: matched to every writer before t = 0,
            # or a loaded machine's first seconds of /odom reach neither the bag nor the view
            short = wait_matched(("recorder", "foxglove_bridge"), MATCH_TIMEOUT_S)
            if short:
                self.say(f"[launcher] warning: after {MATCH_TIMEOUT_S:g} s the recorder / live view had not matched "
                         f"every writer of {', '.join(short)}; their first messages may be missing")
        return True

    def run(self) -> None:
        """Publish /clock at ``rate`` x real time until the duration, supervising every 0.1 s."""
        from fitorobot_msgs_py import Clock, time_from_nanoseconds

        self.say(f"[launcher] all {len(self.names)} nodes up; sim time runs at {self.settings.rate:g}x real time "
                 f"for {self.graph.duration:.1f} s (lease {self.settings.lease_s:g} s)")
        step_ns = round(CLOCK_STEP_S * 1e9)
        wall0 = time.monotonic()
        self.liveness.start(0.0)
        k = 0
        while self.t_ns < self.stop_at_ns:
            if self.interrupted.is_set() and not self.stopping:
                self._brake_for_stop()
            elif len(self.signals) > 1:  # a second Ctrl-C or SIGTERM during the brake window: stop now
                self.say("[launcher] second signal: stopping without waiting for the brake")
                break
            self.t_ns += step_ns
            self._pace(wall0 + self.t_ns / 1e9 / self.settings.rate)
            self.clock.publish(Clock(clock=time_from_nanoseconds(self.t_ns)))
            k += 1
            if k % 10 == 0:
                self.bus.spin_once(0.0)
                if self.progress is not None:
                    self.progress(self.t_ns / 1e9, self.graph.duration)
                self._supervise()
        self.outcome.wall_time_s = time.monotonic() - wall0

    def drain(self) -> None:
        """The last clock ticks, the track loops' state, the bag closed (clean) or kept as .part."""
        from fitorobot_msgs_py import Clock, time_from_nanoseconds

        if self.bus is not None and self.ready:
            for _ in range(3):  # the last tick, against a lost sample
                self.clock.publish(Clock(clock=time_from_nanoseconds(self.t_ns)))
                self.bus.spin_once(0.05)
            settle = time.monotonic() + 1.0
            while time.monotonic() < settle:
                self.bus.spin_once(0.05)
        self.outcome.sim_time_s = self.t_ns / 1e9
        self.outcome.max_heartbeat_gap_s = {k: round(v, 3) for k, v in sorted(self.liveness.max_silence.items())}
        if self.progress is not None and self.ready:
            self.progress(self.t_ns / 1e9, self.graph.duration)
        if self.braking:
            self.outcome.braking_at = self.braking[0]
            self.say(f"[launcher] track_loops braking since t = {self.braking[0]:.2f} s")
        if self.recorder is not None:
            clean = not self.outcome.reasons
            bag = self.recorder.close() if clean else self.recorder.abort(self.outcome.message)
            self.outcome.recording = self.recorder.entry(bag, complete=clean and self.recorder.error is None)
            self.recorder = None

    def report(self) -> Outcome:
        """Shutdown failures, the evaluation's results, the final status."""
        o = self.outcome
        bad = [c for c in self.sup.children.values()
               if c.proc.returncode not in (0, None) and c.name not in o.dead + o.hung]
        for c in bad:
            o.reasons.append(f"node '{c.name}' exited with code {c.proc.returncode} at shutdown "
                             f"(log {self.sup.log_name(c)})")
        out_file = self._output_file()
        if out_file is not None and out_file.exists():
            data = json.loads(out_file.read_text(encoding="utf-8"))
            o.results = data["results"]
            o.table = {k: np.asarray(v, dtype=float) for k, v in data["table"].items()}
        elif not o.reasons:
            o.reasons.append("the evaluation node wrote no results")
        if o.status not in ("interrupted", "terminated"):
            o.status = "failed" if o.reasons else "ok"
        self._record_hangs()
        if o.status == "ok":
            gap = max(o.max_heartbeat_gap_s.values(), default=0.0)
            self.say(f"[launcher] all {len(self.names)} nodes ran to t = {o.sim_time_s:.2f} s and stopped cleanly "
                     f"(longest heartbeat gap {gap:.2f} s, lease {self.settings.lease_s:g} s)")
        return o

    # ------------------------------------------------------------------ helpers

    def _connect(self) -> None:
        from fitorobot_msgs_py import Clock, NodeStatus, TrackLoopStatus
        from fitorobot_nav.nodes.common import STATUS_TOPIC
        from fitorobot_nav.runtime.api import QOS_LATCHED_READER

        self.bus = make_process_transport(self.transport, use_sim_time=False, echo_logs=False)
        self.me = self.bus.create_node("launcher")
        self.clock = self.me.create_publisher(Clock, "/clock", QoS(depth=1))
        self.me.create_subscription(NodeStatus, STATUS_TOPIC, self._on_status, QOS_LATCHED_READER)
        self.me.create_subscription(NodeStatus, HEARTBEAT_TOPIC, self._on_beat, QoS(depth=100))
        self.me.create_subscription(TrackLoopStatus, "/track_loops/status", self._on_loops)
        self._pubs = _publication_reader(self.bus)

    def _close(self) -> None:
        if self.recorder is not None:  # not closed by drain: an exception on the way
            self.recorder.abort(self.outcome.message or "the run did not complete")
        others = [n for n in self.names if n in self.sup.children and self.sup.children[n].kind != "evaluation"]
        self.sup.stop(others, self.ready)  # the evaluation last, so that it writes its results
        self.sup.stop([n for n in self.names if n in self.sup.children and n not in others], self.ready)
        if self.bus is not None:
            self.me.destroy()
            self.bus.shutdown()

    def _output_file(self) -> Path | None:
        return next((Path(s.parameters["output_path"]) for s in self.graph.nodes
                     if s.kind == "evaluation" and s.parameters.get("output_path")), None)

    def _on_sigint(self, signum: int, frame: Any) -> None:
        self.signals.append(signum)
        self.interrupted.set()
        if self.bus is not None:
            self.bus.wake()

    def _stop_status(self) -> None:
        """interrupted (SIGINT, exit 130) or terminated (SIGTERM, exit 143): the first signal decides."""
        if self.signals and self.signals[0] == signal.SIGTERM:
            self.outcome.status = "terminated"
            self.outcome.reasons = [r.replace("interrupted (Ctrl-C)", "terminated (SIGTERM)")
                                    for r in self.outcome.reasons]

    def _brake_for_stop(self) -> None:
        """Ctrl-C or SIGTERM: the controller is stopped first and the clock kept for the track
        loops' command timeout and the brake (as after a failure), so that the robot is at rest
        before the other nodes stop; their outputs (summary, trajectory, logs) are then kept."""
        what = "terminated (SIGTERM)" if self.signals and self.signals[0] == signal.SIGTERM else "interrupted (Ctrl-C)"
        self.stopping = [n for n in self.names if n in self.sup.children
                         and self.sup.children[n].kind == "controller"] or ["-"]
        for n in self.stopping:
            if n in self.sup.children:
                self.sup.children[n].reported = True  # stopped on purpose: not a death
        # SIGTERM: the clock runs, so the controller may be inside an OSQP solve, which answers
        # SIGINT with a KeyboardInterrupt ("Solver interrupted"); the node runner stops on both
        self.sup.stop([n for n in self.stopping if n in self.sup.children], self.ready, signum=signal.SIGTERM)
        self._fail(f"{what} at t = {self.t_ns / 1e9:.2f} s: the controller stopped, the tracks braked, "
                   "then all nodes stopped", interrupted=True)
        self._stop_status()
        timeout = _track_timeout(self.graph)
        self.stop_at_ns = self.t_ns + round((timeout + BRAKE_AFTER_TIMEOUT_S) * 1e9)
        self.say(f"[launcher] keeping the clock for the command timeout ({timeout:.2f} s) and the brake, "
                 "then stopping the rest (a second signal stops at once)")

    def _record_hangs(self) -> None:
        """--on-hang wait: each hang with how long the node stayed silent (into summary.json)."""
        for h in self.outcome.hangs:
            gap = self.liveness.max_silence.get(h["node"])
            last = self.liveness.last.get(h["node"])
            h["resumed"] = bool(last is not None and last > h["detected_at_s"])
            h["longest_silence_s"] = round(gap if h["resumed"] and gap is not None
                                           else self.outcome.sim_time_s - (last or 0.0), 3)

    def _on_status(self, m: Any) -> None:
        pid = dict(zip(m.keys, m.values)).get("pid")
        child = self.sup.children.get(m.node)
        if child is not None and pid is not None and int(pid) != child.proc.pid:
            if not self.foreign:
                self.foreign.append(f"another run is on ROS_DOMAIN_ID={getattr(self.bus, 'domain_id', '?')}: "
                                    f"node '{m.node}' reports from pid {int(pid)}, ours is {child.proc.pid}; "
                                    "use a free domain")
            return
        self.ready.setdefault(m.node, time.monotonic())

    def _on_beat(self, m: Any) -> None:
        pid = dict(zip(m.keys, m.values)).get("pid")
        child = self.sup.children.get(m.node)
        if child is not None and pid is not None and int(pid) == child.proc.pid:
            self.liveness.beat(m.node, self.t_ns / 1e9)

    def _on_loops(self, m: Any) -> None:
        from fitorobot_msgs_py import sec_from_time

        if m.braking and not self.braking:
            self.braking.append(sec_from_time(m.header.stamp))

    def _pace(self, target: float) -> None:
        while True:
            left = target - time.monotonic()
            if left <= 0:
                return
            self.bus.spin_once(min(left, 0.02))

    def _startup_failure(self, limit: float) -> str | None:
        dead = self.sup.dead()
        if self.foreign:
            return self.foreign[0]
        if dead:
            self.outcome.dead = [c.name for c in dead]
            return "; ".join(f"node '{c.name}' died during start-up (exit code {c.proc.returncode}, "
                             f"log {self.sup.log_name(c)})" for c in dead)
        if self.interrupted.is_set():
            return "interrupted (Ctrl-C) during start-up"
        if time.monotonic() > limit:
            return f"nodes {sorted(set(self.names) - set(self.ready))} did not report in {READY_TIMEOUT_S:.0f} s"
        return None

    def _supervise(self) -> None:
        """Dead and hung nodes, a second writer, another run: fail (once), keep the clock
        for the track loops' command timeout so that the tracks brake, then stop."""
        now = self.t_ns / 1e9
        for c in self.sup.dead():
            self.outcome.dead.append(c.name)
            self._fail(f"node '{c.name}' died (exit code {c.proc.returncode}) at t = {now:.2f} s; "
                       f"log: {self.sup.log_name(c)}")
        for name, silent in self.liveness.check(now, exclude=[*self.outcome.dead, *self.stopping]):
            self.outcome.hung.append(name)
            what = (f"node '{name}' hung: no heartbeat for {silent:.2f} s (lease {self.settings.lease_s:g} s) "
                    f"at t = {now:.2f} s")
            if self.settings.on_hang == "wait":
                self.say(f"[launcher] {what} (--on-hang wait: the run goes on)")
                self.outcome.hangs.append({"node": name, "detected_at_s": round(now, 3),
                                           "silent_at_detection_s": round(silent, 3)})
                continue
            if self.sup.children[name].kind == "evaluation":
                # killed, it would take the run's trajectory with it: woken (a SIGSTOP) and
                # stopped last as usual, so that it writes what it sampled (issue 27 row 7)
                self.sup.resume(name)
                self._fail(what + "; resumed (SIGCONT) to write its results, the rest stopped")
                continue
            self.sup.kill(name)
            self._fail(what + "; killed")
        if self.foreign:
            self._fail(self.foreign.pop())
        if self._pubs is not None:
            self.writers.update(self._pubs.take(N=256))
            dups = self.writers.duplicates()
            if dups:
                self._fail(describe_duplicates(dups))

    def _fail(self, reason: str, interrupted: bool = False) -> None:
        self.say(f"[launcher] {reason}")
        self.outcome.reasons.append(reason)
        if interrupted:
            self.outcome.status = "interrupted"
            if not self.stopping:
                self.stop_at_ns = self.t_ns
            return
        if self.failed_at is None:
            self.failed_at = self.t_ns / 1e9
            timeout = _track_timeout(self.graph)
            # the command timeout, then about 0.6 s (tau 0.25 s) for the brake to bring the tracks to rest
            self.stop_at_ns = min(self.stop_at_ns, self.t_ns + round((timeout + DRAIN_AFTER_TIMEOUT_S) * 1e9))
            self.say(f"[launcher] keeping the clock for the command timeout ({timeout:.2f} s), then stopping the rest")


def _call_hook(hook: Callable[..., Any], bus: Any, clock_ns: Callable[[], int]) -> None:
    """A bus hook; one that takes ``clock_ns`` (the Foxglove view) gets the launcher's simulated
    clock, which its bus (on the wall clock: it drives /clock) cannot give (issue 27 row 25)."""
    import inspect

    try:
        takes = "clock_ns" in inspect.signature(hook).parameters
    except (TypeError, ValueError):
        takes = False
    if takes:
        hook(bus, clock_ns=clock_ns)
    else:
        hook(bus)


def run_graph(plan: RunPlan, progress: Callable[[float, float], None] | None = None,
              echo: Callable[[str], None] | None = None, bus_hooks: Sequence[Callable[[Any], Any]] = ()) -> Outcome:
    """Run every node of the plan's graph in its own process on its transport, with its launch
    settings, recording and output folder; see :class:`Launch`."""
    return Launch(plan.graph, plan.options.transport, plan.work_dir, plan.launch, plan.record, progress, echo,
                  plan.run_info(), bus_hooks).execute()


def _publication_reader(bus: Any) -> Any:
    """A DCPSPublication reader on a DDS bus (publication matching); None on other backends."""
    dp = getattr(bus, "dp", None)
    if dp is None:
        return None
    from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication

    return BuiltinDataReader(dp, BuiltinTopicDcpsPublication)


def _track_timeout(graph: Any) -> float:
    for s in graph.nodes:
        if s.kind == "track_loops":
            return float(s.parameters.get("timeout_s", 1.0))
    return 1.0


def _start_recorder(bus: Any, record: str | Path, run_info: Mapping[str, Any] | None, say: Callable[[str], None],
                    clock_ns: Callable[[], int] | None = None) -> Any:
    """A recorder node in the launcher's process, on every topic discovered in the graph."""
    from fitorobot_msgs_py import get_type
    from fitorobot_nav.bags import start_recording

    table: dict[str, tuple[type, tuple[QoS, ...]]] = {}
    # one row per writer where the backend can say (dds): one offered_qos_profiles entry each
    for info in (getattr(bus, "publications", None) or bus.topics)():  # lazily: not every backend has both
        try:
            cls = get_type(info.type_name)
        except KeyError:
            continue  # a foreign type on the domain: not ours to record
        prev = table.get(info.name, (cls, ()))
        table[info.name] = (cls, (*prev[1], info.qos))
    rec = start_recording(bus, record, topics=table, run_info=dict(run_info or {}), clock_ns=clock_ns)
    say(f"[launcher] recording {len(table)} topics to {record}")
    return rec
