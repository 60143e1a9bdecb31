"""Discovery as a ROS 2 Jazzy user meets it, against the real rclpy (Fast DDS, Jazzy's default
middleware) and the jazzy-probe (Cyclone DDS 0.10.5, ../shared/tools/jazzy-probe), in network
namespaces this test makes: two "hosts" joined by a veth pair (10.217.N.1 / .2), each with `lo`
(no multicast, as on Linux) and a default route on the veth, as a machine on a LAN has.

- our default `launch --transport dds` (no ROS variable, domain 0) on host A: a default rclpy node
  on A started before it, and another started 60 s after it, a laptop's default rclpy node on
  host B 60 s after, and the probe as a default Jazzy rmw_cyclonedds node on A 60 s after, all
  see it: /odom within 5 s, our seven nodes; every topic we publish is received by rclpy with its
  type and offered QoS; then the controller, from the parameter file the launch wrote, on the
  rclpy backend: rclpy's parameter client lists and gets its parameters, equal to the file, and
  its set is refused with the reason;
- ROS_STATIC_PEERS=<laptop> on the robot only, multicast off on every link: the laptop's
  default rclpy node, started 15 s later, receives /odom and lists the seven nodes;
- ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_LOCALHOST_ONLY as Jazzy documents them, for us and for a
  Fast DDS peer with the same setting: packets counted on the far end of the veth.

The launches run at --rate 0.3 (sim time per wall second) so that 60 s of wall time cost the CPU
of 20 s of simulation; discovery does not depend on the rate.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from rclpy_support import need_rclpy
from test_ros_network import JAZZY_SUBNET, Namespaces, _netns_or_skip, _run

ROOT = Path(__file__).resolve().parents[1]
LISTENER = ROOT / "tests" / "rclpy_listener.py"
OUR_NODES = ["controller", "evaluation", "launcher", "localiser", "planner", "plant", "track_loops"]
ROS_VARS = ("FITOROBOT_NAV_DISCOVERY", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY",
            "CYCLONEDDS_URI", "ROS_DOMAIN_ID", "RMW_IMPLEMENTATION")


def _default_env(**extra: str) -> dict[str, str]:
    """A Jazzy user's shell: none of the ROS discovery variables (domain 0)."""
    env = {k: v for k, v in os.environ.items() if k not in ROS_VARS}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    env.update(extra)
    return env


def _hosts(tag: str, multicast: bool = True) -> Namespaces:
    nss = Namespaces(tag, 2, veth=True)
    for ns, dev in zip(nss.names, ("va", "vb")):
        _run(["ip", "-n", ns, "route", "add", "default", "dev", dev])
        if not multicast:
            _run(["ip", "-n", ns, "link", "set", dev, "multicast", "off"])
    return nss


@pytest.fixture(scope="module")
def messages() -> None:
    """fitorobot_msgs / tf2_msgs for the rclpy listeners (built on first use), on the
    environment the subprocesses inherit."""
    need_rclpy()
    _netns_or_skip()
    from fitorobot_nav.runtime.ros2_msgs import ensure_messages

    ensure_messages()


def _listener(ns: str, out: Path, seconds: float, env: dict[str, str], *args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, str(LISTENER), str(out), str(seconds), *args],
                            env=env, cwd="/", stdout=subprocess.DEVNULL, stderr=open(f"{out}.log", "w"))


def _launch(ns: str, tmp: Path, env: dict[str, str], duration: float) -> tuple[subprocess.Popen[bytes], Path, float]:
    log = tmp / "launch.log"
    with open(log, "w") as f:
        p = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "fitorobot_nav", "launch", "--transport", "dds",
                              "--duration", str(duration), "--rate", "0.3", "--out", str(tmp / "run")],
                             stdout=f, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    limit = time.monotonic() + 180  # a guard against a hung launch, not a speed assertion
    while "nodes up" not in log.read_text() and p.poll() is None and time.monotonic() < limit:
        time.sleep(0.1)
    assert "nodes up" in log.read_text(), log.read_text()[-3000:]
    return p, log, time.monotonic()


def _finish(procs: list[subprocess.Popen[bytes]], launch: subprocess.Popen[bytes]) -> None:
    """Wait for the listeners, then stop the launch as Ctrl-C does (its nodes stop cleanly)."""
    for p in procs:
        p.wait(timeout=120)
    if launch.poll() is None:
        launch.send_signal(signal.SIGINT)
    launch.wait(timeout=180)


@pytest.fixture(scope="module")
def probe_or_none(tmp_path_factory: pytest.TempPathFactory) -> Path | None:
    """The jazzy-probe (test_ros_network's build) where ../shared is beside the repository."""
    import test_ros_network

    if not (test_ros_network.PROBE_SRC / "jazzy_probe.c").is_file():
        return None
    return test_ros_network.probe.__wrapped__(tmp_path_factory)


@pytest.fixture(scope="module")
def default_launch(messages: None, probe_or_none: Path | None, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    probe = probe_or_none
    tmp = tmp_path_factory.mktemp("jazzy_default")
    nss = _hosts("jd")
    a, b = nss.names
    env = _default_env()
    try:
        early = _listener(a, tmp / "early.json", 85.0, env)  # a Jazzy user's node already running
        time.sleep(3.0)
        launch, log, t_up = _launch(a, tmp, env, duration=26.0)  # ~85 s of wall time
        while time.monotonic() < t_up + 60.0:
            time.sleep(0.2)
        late = [_listener(a, tmp / "late.json", 10.0, env, "--until", "7"),
                _listener(b, tmp / "laptop.json", 10.0, env, "--until", "7")]
        penv = {"PATH": os.environ.get("PATH", ""), "CYCLONEDDS_URI": JAZZY_SUBNET}  # a default Jazzy rmw_cyclonedds node
        probe_out = None if probe is None else subprocess.run(
            ["ip", "netns", "exec", a, str(probe), "sub", "8"], capture_output=True, text=True, env=penv, timeout=60).stdout
        _finish([early, *late], launch)
    finally:
        nss.close()
    out = {k: json.loads((tmp / f"{k}.json").read_text()) for k in ("early", "late", "laptop")}
    out.update(probe=probe_out, log=log.read_text(), run=tmp / "run")
    return out


def test_a_default_jazzy_node_60s_late_on_the_same_host_sees_our_default_launch(default_launch: dict[str, Any]) -> None:
    late = default_launch["late"]
    print("late rclpy node on the launch's host:", late["nodes"], {t: r["first_s"] for t, r in late["seen"].items()
                                                                   if t in ("/odom", "/cmd_vel")})
    assert late["nodes"] == OUR_NODES
    assert late["seen"]["/odom"]["first_s"] is not None and late["seen"]["/odom"]["first_s"] <= 5.0, late["seen"].get("/odom")
    assert late["seen"]["/odom"]["sample"]["frame_id"] == "odom"


def test_a_laptop_on_the_subnet_sees_it_too(default_launch: dict[str, Any]) -> None:
    """What the default does on a user's network: as a default Jazzy node, reachable from the subnet."""
    lap = default_launch["laptop"]
    assert lap["nodes"] == OUR_NODES
    assert lap["seen"]["/odom"]["first_s"] is not None and lap["seen"]["/odom"]["first_s"] <= 5.0, lap["seen"].get("/odom")


def test_a_cyclone_0105_jazzy_node_60s_late_sees_it(default_launch: dict[str, Any]) -> None:
    from test_ros_network import _counts

    if default_launch["probe"] is None:
        pytest.skip("jazzy-probe sources not found (../shared/tools/jazzy-probe beside the repository)")
    n_cmd, n_odom = _counts(default_launch["probe"])
    # measured: 8 s at --rate 0.3 carry ~7 /cmd_vel and ~120 /odom
    assert n_cmd >= 2 and n_odom >= 30, default_launch["probe"]


def test_a_node_started_before_us_receives_every_topic_we_publish(default_launch: dict[str, Any]) -> None:
    """rclpy subscribers (rclpy's message classes: the wire decoded by ROS 2's own type support)
    on every topic of ours, with the QoS its writer offers."""
    early = default_launch["early"]
    assert early["nodes"] == OUR_NODES
    ours = {t: types for t, types in early["topics"].items()  # published: a subscription alone makes a topic too
            if t not in ("/rosout", "/parameter_events") and early["publishers"].get(t, 0) > 0}
    assert len(ours) >= 18, ours
    for topic, types in ours.items():
        row = early["seen"].get(topic)
        assert row is not None and row["type"] == types[0], (topic, types, row)
        assert row["count"] > 0, (topic, row)
    odom = early["seen"]["/odom"]
    assert odom["sample"]["frame_id"] == "odom" and odom["sample"]["child_frame_id"] == "base_link"
    assert odom["reliability"] == 1  # RELIABLE, as the plant offers it
    assert early["seen"]["/tf_static"]["durability"] == 1  # TRANSIENT_LOCAL: tf2's latched tree
    assert early["seen"]["/joint_states"]["reliability"] == 2  # BEST_EFFORT: the sensor-data profile


def test_rclpy_parameter_client_gets_the_controllers_parameter_file(default_launch: dict[str, Any],
                                                                    tmp_path: Path) -> None:
    """The controller, started from the parameter file the launch wrote for it, on the rclpy
    backend (`fitorobot-nav node controller --transport rclpy`); rclpy's parameter client lists
    every parameter and gets each: equal to the file (None and empty lists, which ROS 2
    parameters cannot hold, are left out), and its set is refused with the reason.

    Not against the DDS backend: a Fast DDS client's request carries its correlation id in the
    RTPS inline QoS, rmw_cyclonedds' (ours) in the payload, so Cyclone cannot read it
    ("deserialization ... ListParameters_Request_ failed", measured); Jazzy's rmw_fastrtps and
    rmw_cyclonedds do not serve each other's service clients either. The DDS backend's services
    are checked with an rmw_cyclonedds-format client [test_parameters.py]."""
    import yaml

    from fitorobot_nav.app.launcher import HEARTBEAT_PARAMETER
    from fitorobot_nav.runtime.api import flat_parameters

    pfile = next(default_launch["run"].rglob("controller.yaml"))
    want = flat_parameters(yaml.safe_load(pfile.read_text())["controller"]["ros__parameters"])
    want.pop(HEARTBEAT_PARAMETER, None)
    want = {k: v for k, v in want.items() if v is not None and v != []}
    nss = Namespaces("pc", 1, lo_multicast=True)
    env = _default_env()
    try:
        node = subprocess.Popen(["ip", "netns", "exec", nss.names[0], sys.executable, "-m", "fitorobot_nav", "node",
                                 "controller", "--params-file", str(pfile), "--transport", "rclpy"],
                                env=env, cwd=ROOT, stdout=open(tmp_path / "controller.log", "w"), stderr=subprocess.STDOUT)
        try:
            client = _listener(nss.names[0], tmp_path / "params.json", 60.0, env, "--params", "controller", "--until", "1")
            client.wait(timeout=120)
        finally:
            node.send_signal(2)
            node.wait(timeout=60)
    finally:
        nss.close()
    got = json.loads((tmp_path / "params.json").read_text())["parameters"]
    assert "values" in got, (got, (tmp_path / "controller.log").read_text()[-3000:])
    values = {k: v for k, v in got["values"].items() if k != "start_type_description_service"}  # rclpy's own
    assert set(values) == set(want), set(values) ^ set(want)
    from rclpy.parameter import Parameter

    def ros_form(v: Any) -> Any:  # nested / mixed lists: declared as their JSON text (rclpy_backend)
        try:
            Parameter("p", value=v)
            return v
        except TypeError:
            return json.dumps(v, default=str)

    for name, value in want.items():
        assert values[name] == ros_form(value), (name, values[name], value)
    assert got["set"]["successful"] is False and "read once when the node starts" in got["set"]["reason"]


def test_static_peers_on_the_robot_only_without_multicast(messages: None, tmp_path: Path) -> None:
    """Two hosts, multicast off on every link; ROS_STATIC_PEERS=<laptop> on the robot only. The
    laptop's default rclpy node joins 15 s after the launch is up. Its own announcements go to
    multicast, which is off: it learns of the robot from the robot's next unicast announcement
    (Cyclone's Discovery/SPDPInterval, 30 s, as for a Jazzy rmw_cyclonedds robot), so it listens
    for 40 s. Before the initial peers were kept, Cyclone 11 had stopped announcing to the
    laptop after 30 s and it received nothing."""
    nss = _hosts("sp", multicast=False)
    a, b = nss.names
    try:
        launch, log, t_up = _launch(a, tmp_path, _default_env(ROS_STATIC_PEERS=f"{nss.subnet}.2"), duration=18.0)
        while time.monotonic() < t_up + 15.0:
            time.sleep(0.2)
        lap = _listener(b, tmp_path / "laptop.json", 40.0, _default_env(), "--until", "7")
        _finish([lap], launch)
    finally:
        nss.close()
    got = json.loads((tmp_path / "laptop.json").read_text())
    print("static peers: the laptop's first /odom after", got["seen"].get("/odom", {}).get("first_s"), "s")
    assert got["nodes"] == OUR_NODES, got["nodes"]
    assert got["seen"]["/odom"]["count"] > 0, got["seen"].get("/odom")


SNIFF = """
import socket, sys, time
s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.ntohs(0x0800)); s.bind((sys.argv[1], 0)); s.settimeout(0.2)
n = 0; t0 = time.monotonic()
while time.monotonic() - t0 < float(sys.argv[2]):
    try:
        pkt = s.recv(65535)
    except socket.timeout:
        continue
    n += pkt[14 + 9] == 17  # UDP over IPv4, arriving at this end of the veth
print(n)
"""

PUBLISHER = """
import sys, time
from fitorobot_msgs_py import Twist
from fitorobot_nav.runtime.api import make_transport
tr = make_transport("dds", echo_logs=False); pub = tr.create_node("ranged_talker").create_publisher(Twist, "/cmd_vel")
t0 = time.monotonic()
while time.monotonic() - t0 < float(sys.argv[1]):
    pub.publish(Twist()); tr.spin_once(0.1)
"""

#: setting -> (a Fast DDS node with the same setting on our host receives us, anything reaches the other host)
RANGES = {"ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET": (True, True),
          "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST": (True, False),
          "ROS_LOCALHOST_ONLY=1": (True, False),
          "ROS_AUTOMATIC_DISCOVERY_RANGE=OFF": (False, False)}


def test_discovery_ranges_as_jazzy_documents_them(messages: None, tmp_path: Path) -> None:
    """Each setting on both sides of one host: our talker, a Fast DDS listener beside it; the UDP
    packets reaching the other host counted on its end of the veth. All settings at once, each
    on its own pair of namespaces."""
    runs = []
    try:
        for k, setting in enumerate(RANGES):
            nss = _hosts(f"r{k}")
            a, b = nss.names
            key, _, value = setting.partition("=")
            env = _default_env(**{key: value})
            sniff = subprocess.Popen(["ip", "netns", "exec", b, sys.executable, "-c", SNIFF, "vb", "22"],
                                     stdout=subprocess.PIPE, text=True)
            talker = subprocess.Popen(["ip", "netns", "exec", a, sys.executable, "-c", PUBLISHER, "22"], env=env, cwd=ROOT)
            listener = _listener(a, tmp_path / f"r{k}.json", 20.0, env)
            runs.append((setting, nss, sniff, talker, listener))
        results = {}
        for setting, _, sniff, talker, listener in runs:
            listener.wait(timeout=60)
            talker.wait(timeout=60)
            packets = int(sniff.communicate(timeout=60)[0].strip())
            got = json.loads((tmp_path / f"r{list(RANGES).index(setting)}.json").read_text())
            results[setting] = (got["seen"].get("/cmd_vel", {}).get("count", 0), packets)
    finally:
        for _, nss, *_ in runs:
            nss.close()
    print(results)
    for setting, (same_host, other_host) in RANGES.items():
        received, packets = results[setting]
        assert (received > 0) == same_host, (setting, results[setting])
        assert (packets > 0) == other_host, (setting, results[setting])
