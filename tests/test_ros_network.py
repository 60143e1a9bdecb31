"""Discovery like Jazzy's, checked with a Jazzy-like listener in network namespaces this test
creates (nothing leaves the host): `launch --transport dds` with ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET
is received by the jazzy-probe (a C participant on Cyclone DDS 0.10.5, the library Jazzy's rmw
links; ../shared/tools/jazzy-probe) configured with exactly the fragment rmw_cyclonedds builds
for a default Jazzy node (SUBNET, no static peers):

- in one namespace with only `lo` (multicast on);
- across two namespaces joined by a veth pair (the project in one, the listener in the other):
  our participants advertise the veth address, not 127.0.0.1 (read from the listener's
  Cyclone discovery trace).

Skipped, with the reason, where namespaces cannot be created (no root, no `ip`) or the probe
cannot be built (no gcc, no ../shared). The configuration strings themselves are checked
without a network against rmw_node.cpp's text (test_discovery_config_*).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tarfile
import time
from pathlib import Path
from typing import Any

import pytest

from fitorobot_nav.runtime.discovery import (
    DiscoveryOptions,
    domain_config,
    options_from_environment,
    rmw_cyclonedds_config,
)

ROOT = Path(__file__).resolve().parents[1]
PROBE_SRC = ROOT.parent / "shared" / "tools" / "jazzy-probe"
# rmw_node.cpp check_create_domain, Jazzy, for RMW_AUTOMATIC_DISCOVERY_RANGE_SUBNET with no static peers
JAZZY_SUBNET = ("<CycloneDDS><Domain><Discovery><ParticipantIndex>auto</ParticipantIndex>"
                "<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex></Discovery></Domain></CycloneDDS>,")


# ---------------------------------------------------------------------- no network needed

def test_discovery_config_is_rmw_cyclonedds_text() -> None:
    loop = "LOOPBACK"

    def domain_config(env: dict[str, str], _loop: str) -> str:  # rmw's text alone (no KEEP_INITIAL_PEERS)
        options = options_from_environment(env)
        assert options is not None
        return rmw_cyclonedds_config(options, env.get("CYCLONEDDS_URI", ""))

    assert domain_config({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, loop) == JAZZY_SUBNET
    assert domain_config({"ROS_AUTOMATIC_DISCOVERY_RANGE": ""}, loop) == JAZZY_SUBNET  # rcl: empty -> SUBNET
    assert domain_config({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "CYCLONEDDS_URI": "file:///x.xml"},
                         loop) == JAZZY_SUBNET + "file:///x.xml"
    assert domain_config({"ROS_STATIC_PEERS": "10.0.0.7;;robot.local"}, loop) == (
        "<CycloneDDS><Domain><Discovery><ParticipantIndex>auto</ParticipantIndex>"
        "<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex><Peers><Peer address=\"10.0.0.7\"/>"
        "<Peer address=\"robot.local\"/></Peers></Discovery></Domain></CycloneDDS>,")
    assert domain_config({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_STATIC_PEERS": "10.0.0.7"}, loop) == (
        "<CycloneDDS><Domain><General><AllowMulticast>false</AllowMulticast></General>"
        "<Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>"
        "<Peers><Peer address=\"localhost\"/><Peer address=\"10.0.0.7\"/></Peers></Discovery></Domain></CycloneDDS>,")
    assert domain_config({"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF", "ROS_STATIC_PEERS": "10.0.0.7"}, loop) == (
        "<CycloneDDS><Domain><General><AllowMulticast>false</AllowMulticast></General>"
        f"<Discovery><ParticipantIndex>none</ParticipantIndex><Tag>ros_discovery_off_{os.getpid()}</Tag>"
        "</Discovery></Domain></CycloneDDS>,")
    # SYSTEM_DEFAULT: no fragment at all, only CYCLONEDDS_URI (empty: Cyclone's defaults)
    assert domain_config({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT", "ROS_STATIC_PEERS": "10.0.0.7"}, loop) == ""


def test_our_configuration_is_jazzys_default_plus_kept_initial_peers() -> None:
    """No ROS variable: Jazzy's default (SUBNET) fragment; FITOROBOT_NAV_DISCOVERY=loopback: ours;
    every configuration we build keeps its initial peers (Cyclone 11 would prune them after 30 s),
    placed before CYCLONEDDS_URI's part so that an explicit setting there still wins."""
    from fitorobot_nav.params import ConfigError
    from fitorobot_nav.runtime.discovery import KEEP_INITIAL_PEERS

    loop = "<CycloneDDS>LOOP</CycloneDDS>"
    assert domain_config({}, loop) == JAZZY_SUBNET + KEEP_INITIAL_PEERS + ","
    assert domain_config({"FITOROBOT_NAV_DISCOVERY": "loopback"}, loop) == KEEP_INITIAL_PEERS + "," + loop
    assert domain_config({"CYCLONEDDS_URI": "file:///x.xml"}, loop) is None  # Cyclone reads it itself
    assert domain_config({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "CYCLONEDDS_URI": "file:///x.xml",
                          "FITOROBOT_NAV_DISCOVERY": "loopback"}, loop) == JAZZY_SUBNET + KEEP_INITIAL_PEERS + ",file:///x.xml"
    assert domain_config({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT"}, loop) == KEEP_INITIAL_PEERS
    with pytest.raises(ConfigError, match="FITOROBOT_NAV_DISCOVERY='lo'"):
        domain_config({"FITOROBOT_NAV_DISCOVERY": "lo"}, loop)


def test_discovery_environment_as_rcl_reads_it(capsys: pytest.CaptureFixture[str]) -> None:
    assert options_from_environment({}) is None
    assert options_from_environment({"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF", "ROS_STATIC_PEERS": "a"}) == DiscoveryOptions("OFF")
    assert options_from_environment({"ROS_LOCALHOST_ONLY": "1", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
                                     "ROS_STATIC_PEERS": "a"}) == DiscoveryOptions("LOCALHOST")
    assert options_from_environment({"ROS_LOCALHOST_ONLY": "0"}) == DiscoveryOptions("SUBNET")
    assert options_from_environment({"ROS_AUTOMATIC_DISCOVERY_RANGE": "subnet"}) == DiscoveryOptions("LOCALHOST")
    err = capsys.readouterr().err
    assert "Invalid value 'subnet' specified for 'ROS_AUTOMATIC_DISCOVERY_RANGE'" in err and "assuming localhost only" in err
    assert rmw_cyclonedds_config(DiscoveryOptions("SUBNET", ("h",)), "<x/>").endswith("</CycloneDDS>,<x/>")


# ---------------------------------------------------------------------- namespaces

def _run(cmd: list[str], **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=30, **kw)  # type: ignore[call-overload]


def _netns_or_skip() -> None:
    if shutil.which("ip") is None:
        pytest.skip("no 'ip' command: network namespaces cannot be created here")
    name = f"f17chk{os.getpid()}"
    r = _run(["ip", "netns", "add", name])
    if r.returncode != 0:
        pytest.skip(f"cannot create a network namespace ({r.stderr.strip() or 'ip netns add failed'}; needs root)")
    _run(["ip", "netns", "del", name])


@pytest.fixture(scope="module")
def probe(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The jazzy-probe built as its README says (Cyclone DDS 0.10.5 from the shipped tarball)."""
    if not (PROBE_SRC / "jazzy_probe.c").is_file():
        pytest.skip(f"jazzy-probe sources not found at {PROBE_SRC}")
    if shutil.which("gcc") is None:
        pytest.skip("no gcc to build the jazzy-probe")
    d = tmp_path_factory.mktemp("jazzy_probe")
    for f in ("jazzy_probe.c", "ros.idl"):
        shutil.copy(PROBE_SRC / f, d / f)
    with tarfile.open(PROBE_SRC / "cdds-0.10.5-install.tgz") as t:
        t.extractall(d, filter="tar")
    p = d / "cdds-install"
    subprocess.run([str(p / "bin" / "idlc"), "ros.idl"], cwd=d, check=True, capture_output=True)
    subprocess.run(["gcc", "-O1", f"-I{p}/include", "-I.", "jazzy_probe.c", "ros.c", f"-L{p}/lib", "-lddsc",
                    f"-Wl,-rpath,{p}/lib", "-o", "jazzy_probe"], cwd=d, check=True, capture_output=True)
    return d / "jazzy_probe"


class Namespaces:
    """Named network namespaces made (and removed) by the test: lo up in each, optionally
    multicast on lo, optionally a veth pair between the first two (10.217.N.1 / .2)."""

    def __init__(self, tag: str, n: int, lo_multicast: bool = False, veth: bool = False) -> None:
        self.names = [f"f17{tag}{k}_{os.getpid()}" for k in range(n)]
        self.subnet = f"10.217.{os.getpid() % 250}"
        made: list[str] = []
        try:
            for ns in self.names:
                r = _run(["ip", "netns", "add", ns])
                assert r.returncode == 0, r.stderr
                made.append(ns)
                _run(["ip", "-n", ns, "link", "set", "lo", "up"])
                if lo_multicast:
                    _run(["ip", "-n", ns, "link", "set", "lo", "multicast", "on"])
            if veth:
                a, b = self.names[:2]
                for cmd in (["ip", "link", "add", "va", "netns", a, "type", "veth", "peer", "name", "vb", "netns", b],
                            ["ip", "-n", a, "addr", "add", f"{self.subnet}.1/24", "dev", "va"],
                            ["ip", "-n", b, "addr", "add", f"{self.subnet}.2/24", "dev", "vb"],
                            ["ip", "-n", a, "link", "set", "va", "up"], ["ip", "-n", b, "link", "set", "vb", "up"]):
                    r = _run(cmd)
                    assert r.returncode == 0, (cmd, r.stderr)
                limit = time.monotonic() + 10.0  # carrier: Cyclone picks its interfaces at start
                while time.monotonic() < limit and any(
                        "NO-CARRIER" in _run(["ip", "-n", ns, "link", "show", dev]).stdout
                        for ns, dev in ((a, "va"), (b, "vb"))):
                    time.sleep(0.1)
        except BaseException:
            for ns in made:
                _run(["ip", "netns", "del", ns])
            raise

    def close(self) -> None:
        for ns in self.names:
            _run(["ip", "netns", "del", ns])


def _launch_and_listen(ns_launch: str, ns_probe: str, probe: Path, tmp: Path, trace: Path | None = None,
                       duration: float = 5.0, graph_out: Path | None = None,
                       extra: tuple[str, ...] = ()) -> tuple[str, str]:
    """`launch --transport dds` with ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET in ns_launch; once its
    nodes are up, the probe (Jazzy's SUBNET fragment) listens in ns_probe, and with ``graph_out``
    the independent graph observer (tests/ros_graph_listener.py) beside it. (probe output, launch log)"""
    env = {k: v for k, v in os.environ.items() if k not in ("CYCLONEDDS_URI", "ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY")}
    env.update(ROS_DOMAIN_ID="17", ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    log = tmp / "launch.log"
    with open(log, "w") as f:
        launch = subprocess.Popen(["ip", "netns", "exec", ns_launch, sys.executable, "-m", "fitorobot_nav", "launch",
                                   "--transport", "dds", "--duration", str(duration), "--out", str(tmp / "run"), *extra],
                                  stdout=f, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    try:
        limit = time.monotonic() + 180  # a guard against a hung launch, not a speed assertion
        while "nodes up" not in log.read_text() and launch.poll() is None and time.monotonic() < limit:
            time.sleep(0.1)
        assert "nodes up" in log.read_text(), log.read_text()[-3000:]
        penv = {"ROS_DOMAIN_ID": "17", "PATH": os.environ.get("PATH", ""),
                "CYCLONEDDS_URI": JAZZY_SUBNET + ("" if trace is None else
                                                  "<CycloneDDS><Domain><Tracing><Category>config,discovery</Category>"
                                                  f"<OutputFile>{trace}</OutputFile></Tracing></Domain></CycloneDDS>")}
        observer = None
        if graph_out is not None:  # the graph observer: same SUBNET fragment, its own Cyclone (11, PyPI)
            oenv = dict(penv, CYCLONEDDS_URI=JAZZY_SUBNET, PYTHONPATH="")
            observer = subprocess.Popen(["ip", "netns", "exec", ns_probe, sys.executable, str(ROOT / "tests" / "ros_graph_listener.py"),
                                         str(graph_out), str(duration - 1.0)], env=oenv, cwd="/")
        out = subprocess.run(["ip", "netns", "exec", ns_probe, str(probe), "sub", str(duration)], capture_output=True,
                             text=True, env=penv, timeout=120)
        if observer is not None:
            observer.wait(timeout=60)
        launch.wait(timeout=120)
    finally:
        if launch.poll() is None:
            launch.kill()
            launch.wait()
    return out.stdout, log.read_text()


def _counts(probe_out: str) -> tuple[int, int]:
    cmd = re.search(r"rt/cmd_vel right hash: (\d+)", probe_out)
    odom = re.search(r"rt/odom: (\d+) \(last header.frame_id '(\w*)'", probe_out)
    assert cmd and odom, probe_out
    return int(cmd.group(1)), int(odom.group(1))


def test_subnet_launch_reaches_a_default_jazzy_node_on_lo_with_multicast(probe: Path, tmp_path: Path) -> None:
    _netns_or_skip()
    nss = Namespaces("lo", 1, lo_multicast=True)
    try:
        out, log = _launch_and_listen(nss.names[0], nss.names[0], probe, tmp_path,
                                      extra=("--record", str(tmp_path / "l.mcap")))
    finally:
        nss.close()
    n_cmd, n_odom = _counts(out)
    print(f"lo namespace: the probe received /cmd_vel {n_cmd}, /odom {n_odom}")
    # measured: 5 s of sim time give 14 /cmd_vel (all of them: Ts = 0.35 s) and 246-248 /odom (50 Hz)
    assert n_cmd >= 10 and n_odom >= 50, out
    assert "stopped cleanly" in log, log[-2000:]
    # the launcher's recorder joined after the nodes: /tf_static reached it as transient local
    # data, and the tree composes to /odom and the ground truth (tests/test_tf.py)
    from test_tf import check_tree, read_bag

    from fitorobot_nav.app.launch import load_config

    msgs, _ = read_bag(tmp_path / "l.mcap")
    assert len(msgs["/tf_static"]) == 2, [m.transforms for _, m in msgs["/tf_static"]]
    check_tree(msgs, load_config())


@pytest.fixture(scope="module")
def veth_run(probe: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One SUBNET launch in namespace A; the probe and the graph observer in namespace B."""
    _netns_or_skip()
    tmp = tmp_path_factory.mktemp("veth")
    nss = Namespaces("ve", 2, veth=True)
    trace, graph = tmp / "probe_trace.log", tmp / "graph.json"
    try:
        out, log = _launch_and_listen(nss.names[0], nss.names[1], probe, tmp, trace=trace, graph_out=graph)
    finally:
        nss.close()
    return {"probe": out, "log": log, "trace": trace.read_text(), "graph": json.loads(graph.read_text()),
            "subnet": nss.subnet}


def test_subnet_launch_reaches_another_namespace_over_veth(veth_run: dict[str, Any]) -> None:
    n_cmd, n_odom = _counts(veth_run["probe"])
    print(f"veth: the probe received /cmd_vel {n_cmd}, /odom {n_odom}")
    assert n_cmd >= 10 and n_odom >= 50, veth_run["probe"]
    # the listener's view of our participants (Cyclone 11.0.1, the PyPI build): their SPDP locators
    ours = [ln for ln in veth_run["trace"].splitlines()
            if "SPDP ST0" in ln and " NEW " in ln and "/11.0.1/" in ln and '"enclave=/;"' in ln]
    assert len(ours) >= 7, veth_run["trace"][-3000:]  # the launcher and six nodes
    for ln in ours:
        assert f"udp/{veth_run['subnet']}.1:" in ln and "udp/127.0.0.1" not in ln, ln


def _our_participants(g: dict[str, Any]) -> set[str]:
    """The launch's participants: enclave USER_DATA and writers (the probe in B only reads)."""
    writing = {e["participant"] for e in g["endpoints"].values() if e["kind"] == "writer"}
    return {p for p, ud in g["participants"].items() if p != g["me"] and ud == "enclave=/;" and p in writing}


def test_ros_discovery_info_lists_every_node_with_its_endpoints(veth_run: dict[str, Any]) -> None:
    """The observer (rmw_dds_common's definitions, not our code) sees one ParticipantEntitiesInfo
    per process, every node of the launch by name, and each node's reader and writer gids are
    endpoints of that participant on DCPSSubscription / DCPSPublication; every endpoint on a
    ROS topic of our participants belongs to a node, but for the backend's /clock reader."""
    g = veth_run["graph"]
    ours = _our_participants(g)
    assert len(ours) == 7, g["participants"]  # the launcher's process and six node processes
    assert set(g["ros_discovery_info"]) == ours
    names = sorted(n["name"] for p in ours for n in g["ros_discovery_info"][p]["nodes"])
    assert names == sorted(["launcher", "plant", "localiser", "planner", "controller", "track_loops", "evaluation"])
    listed: set[str] = set()
    for p in ours:
        for n in g["ros_discovery_info"][p]["nodes"]:
            assert n["namespace"] == "/"
            assert n["writers"], n  # every node writes at least /node_status
            for kind, gids in (("writer", n["writers"]), ("reader", n["readers"])):
                for gid in gids:
                    ep = g["endpoints"].get(gid)
                    assert ep is not None and ep["kind"] == kind and ep["participant"] == p, (n["name"], gid, ep)
                    listed.add(gid)
    assert sum(e["kind"] == "reader" for k, e in g["endpoints"].items() if k in listed) >= 10
    unlisted = [e for k, e in g["endpoints"].items() if e["participant"] in ours and k not in listed]
    assert all(e["topic"] in ("rt/clock", "ros_discovery_info") for e in unlisted), unlisted
    pei_writers = [e for e in unlisted if e["topic"] == "ros_discovery_info"]
    assert len(pei_writers) == 7 and all(e["kind"] == "writer" for e in pei_writers)


def test_every_endpoint_carries_the_rosbags_type_hash(veth_run: dict[str, Any]) -> None:
    from rosbags.typesys import get_types_from_msg
    from test_parameters import rosbags_store_with_parameter_services

    import fitorobot_msgs_py as fm

    ts = rosbags_store_with_parameter_services()  # the Jazzy store and the parameter services' messages
    for cls in fm.project_types():
        ts.register(get_types_from_msg(fm.msg_file_text(cls), fm.ros_type_name(cls)))
    g = veth_run["graph"]
    ours = _our_participants(g)
    eps = [e for e in g["endpoints"].values() if e["participant"] in ours]
    assert len(eps) > 50, len(eps)
    for e in eps:
        pkg, kind, name = e["type"].split("::")[0], e["type"].split("::")[1], e["type"].split("::")[3][:-1]
        want = f"typehash={ts.hash_rihs01(f'{pkg}/{kind}/{name}')};"
        if kind == "srv":  # rmw's service endpoints: serviceid=<id>;typehash=...;
            assert re.fullmatch(r"serviceid=[0-9a-f]{2}(\.[0-9a-f]{1,2}){15};" + re.escape(want), e["user_data"]), e
        else:
            assert e["user_data"] == want, e
    # the Jazzy probe (Cyclone 0.10.5) reads the same USER_DATA, and rmw's graph cache would add our participants
    # (the observer, without an enclave, is the one participant it would not add)
    assert veth_run["probe"].count("-> graph_cache.add_participant") >= 7, veth_run["probe"]
    rows = [ln.split() for ln in veth_run["probe"].splitlines() if ln[:2] in ("W ", "R ") and " typehash=" in ln]
    # (its snapshot is taken early and holds at most 256 endpoints of each kind)
    assert len(rows) > 50, veth_run["probe"]
    for row in rows:
        th = row[4].removeprefix("typehash=")
        if th.startswith("(absent"):
            assert row[:2] == ["R", "ros_discovery_info"], row  # the observer's (Cyclone 11, no USER_DATA)
            continue
        pkg, kind, _, name = row[2].split("::")
        assert th == ts.hash_rihs01(f"{pkg}/{kind}/{name[:-1]}"), row
    assert int(re.search(r"ros_discovery_info: (\d+)", veth_run["probe"]).group(1)) >= 7  # type: ignore[union-attr]
