"""Publish-to-receive latency and throughput, DDS against in-process, for /cmd_vel
(geometry_msgs/Twist) and 320x240 mono8 images (sensor_msgs/Image), in one run.

Latency: ping-pong with an echo node (on DDS in a child process, over loopback), one-way
= round trip / 2, wall clock (``perf_counter``). Throughput: N messages published back to
back, reliable, until the echo side has received them all (messages per second).
Both are wall-clock figures on a shared machine: compare them within one run.

DDS kinds: ``dds`` is the backend as the stack runs it (in the ROS graph: ros_discovery_info
and the parameter services of each node, runtime/ros_graph.py, runtime/parameters.py);
``dds_bare`` the same without the ROS graph (``DdsTransport(ros_graph=False)`` both sides);
``dds_graph_tf`` the graph on and tf traffic beside the measured topic, as in a launch: the
echo side broadcasts a two-transform TFMessage on /tf at 100 Hz (the plant's and the
localiser's 50 Hz each) and the measuring side subscribes to it.
"""

from __future__ import annotations

import subprocess
import sys
import time
from typing import Any

import numpy as np

from fitorobot_msgs_py import Image, Twist
from fitorobot_nav.runtime.api import QoS, make_process_transport, make_transport

W, H = 320, 240
#: back-to-back messages of the throughput burst per topic (full run; quick: a tenth); the
#: QoS depth (reliable, keep_last) holds the whole burst so nothing is overwritten unacked
BURST = {"cmd_vel": 2000, "image_320x240": 300}


def _qos(name: str) -> QoS:
    return QoS(depth=BURST[name] + 20)


def _msgs() -> dict[str, Any]:
    img = np.random.Generator(np.random.PCG64(0)).integers(0, 256, (H, W), dtype=np.uint8)
    return {"cmd_vel": (Twist, lambda k: Twist(linear=_vec(k))),
            "image_320x240": (Image, lambda k: Image(height=H, width=W, encoding="mono8", step=W,
                                                     data=img.reshape(-1), header=_hdr(k)))}


def _vec(k: int) -> Any:
    from fitorobot_msgs_py import Vector3

    return Vector3(x=float(k))


def _hdr(k: int) -> Any:
    from fitorobot_msgs_py import Header

    return Header(frame_id=str(k))


def _seq(msg: Any) -> int:
    return int(msg.linear.x) if isinstance(msg, Twist) else int(msg.header.frame_id)


TF_RATE_HZ = 100.0
DDS_KINDS = {"dds": {"ros_graph": True}, "dds_bare": {"ros_graph": False}, "dds_graph_tf": {"ros_graph": True}}


def _tf_message() -> Any:
    from fitorobot_msgs_py import Header, TFMessage, TransformStamped

    return TFMessage(transforms=[TransformStamped(header=Header(frame_id="odom"), child_frame_id="base_link"),
                                 TransformStamped(header=Header(frame_id="world"), child_frame_id="base_link_true")])


def echo_main(ros_graph: bool = True, tf: bool = False) -> int:
    """Child process: echo /bench/<name>/ping to /bench/<name>/pong until stdin closes (with
    ``tf``, also broadcast /tf at TF_RATE_HZ)."""
    import threading

    from fitorobot_nav.runtime.api import QOS_TF as TF_QOS

    tr = make_process_transport("dds", use_sim_time=False, echo_logs=False, ros_graph=ros_graph)
    node = tr.create_node("bench_echo")
    if tf:
        from fitorobot_msgs_py import TFMessage

        tf_pub = node.create_publisher(TFMessage, "/tf", TF_QOS)
        node.create_timer(1.0 / TF_RATE_HZ, lambda: tf_pub.publish(_tf_message()))
    for name, (cls, _) in _msgs().items():
        pub = node.create_publisher(cls, f"/bench/{name}/pong", _qos(name))
        node.create_subscription(cls, f"/bench/{name}/ping", pub.publish, _qos(name))

    def until_stdin_closes() -> None:
        sys.stdin.read()
        tr.stop()

    threading.Thread(target=until_stdin_closes, daemon=True).start()
    print("ready", flush=True)
    tr.spin()
    tr.shutdown()
    return 0


def _measure(kind: str, n_lat: int, n_thr: int) -> tuple[dict[str, list[float]], dict[str, float]]:
    samples: dict[str, list[float]] = {}
    ratios: dict[str, float] = {}
    child = None
    if kind == "inproc":
        tr: Any = make_transport("inproc", clock_rate_hz=0, echo_logs=False)
        echo = tr.create_node("bench_echo")
        for name, (cls, _) in _msgs().items():
            pub = echo.create_publisher(cls, f"/bench/{name}/pong", _qos(name))
            echo.create_subscription(cls, f"/bench/{name}/ping", pub.publish, _qos(name))

        def spin(cond: Any, timeout: float) -> bool:
            tr.spin_until(0.0)  # delivers everything queued (synchronous)
            return bool(cond())
    else:
        import os

        from fitorobot_nav.runtime.dds import free_domain

        domain = free_domain(100, 230)  # another run's echo node would answer our pings
        graph, tf = DDS_KINDS[kind]["ros_graph"], kind == "dds_graph_tf"
        tr = make_process_transport("dds", use_sim_time=False, echo_logs=False, domain_id=domain, ros_graph=graph)
        child = subprocess.Popen([sys.executable, "-c", "from fitorobot_nav.runtime.bench_transport import echo_main; "
                                  f"echo_main(ros_graph={graph}, tf={tf})"],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=dict(os.environ, ROS_DOMAIN_ID=str(domain)))
        if tf:
            from fitorobot_msgs_py import TFMessage
            from fitorobot_nav.runtime.api import QOS_TF as TF_QOS

            tf_seen = tr.create_node("bench_tf_listener")
            tf_count = [0]
            tf_seen.create_subscription(TFMessage, "/tf", lambda m: tf_count.__setitem__(0, tf_count[0] + 1), TF_QOS)

        def spin(cond: Any, timeout: float) -> bool:
            limit = time.monotonic() + timeout
            while not cond() and time.monotonic() < limit:
                tr.spin_once(0.001)
            return bool(cond())
    me = tr.create_node("bench")
    try:
        if child is not None:
            assert child.stdout is not None
            child.stdout.readline()  # "ready"
        for name, (cls, make) in _msgs().items():
            _one_topic(kind, name, cls, make, me, tr, spin, n_lat, max(1, BURST[name] * n_thr // 10), samples, ratios)
        if kind == "dds_graph_tf":
            ratios["transport.dds_graph_tf.tf_messages_received"] = float(tf_count[0])
    finally:
        if child is not None:
            assert child.stdin is not None
            child.stdin.close()
            try:
                child.wait(timeout=10)
            except subprocess.TimeoutExpired:
                child.kill()
        tr.shutdown()
    return samples, ratios


def _one_topic(kind: str, name: str, cls: type, make: Any, me: Any, tr: Any, spin: Any, n_lat: int, n_thr: int,
               samples: dict[str, list[float]], ratios: dict[str, float]) -> None:
    got: dict[int, float] = {}

    def on_pong(m: Any) -> None:
        got[_seq(m)] = time.perf_counter()

    me.create_subscription(cls, f"/bench/{name}/pong", on_pong, _qos(name))
    pub = me.create_publisher(cls, f"/bench/{name}/ping", _qos(name))
    k = -1  # discovery / warm-up
    while not spin(lambda: bool(got), 0.2):
        pub.publish(make(k))
        k -= 1
        if k < -300:
            raise RuntimeError(f"{kind}: echo did not answer on /bench/{name}")
    lat = []
    for i in range(n_lat):
        t0 = time.perf_counter()
        pub.publish(make(i))
        if spin(lambda i=i: i in got, 2.0):
            lat.append((got[i] - t0) * 1e3 / 2.0)
    samples[f"transport.{kind}.{name}.latency_one_way"] = lat
    base = 10_000_000
    t0 = time.perf_counter()
    for i in range(n_thr):
        pub.publish(make(base + i))
        if kind != "inproc" and i % 50 == 49:
            tr.spin_once(0.0)
    spin(lambda: sum(1 for s in got if s >= base) >= n_thr, 30.0)
    done = [got[s] for s in got if s >= base]
    if done:
        ratios[f"transport.{kind}.{name}.throughput_msgs_per_s"] = len(done) / max(max(done) - t0, 1e-9)
        ratios[f"transport.{kind}.{name}.throughput_delivered_fraction"] = len(done) / n_thr


def bench_transports(quick: bool) -> tuple[dict[str, list[float]], dict[str, float]]:
    """bench.py provider: inproc and dds, /cmd_vel and 320x240 images."""
    n_lat, n_thr = (50, 1) if quick else (500, 10)  # n_thr: tenths of BURST
    import os

    # a bench stays on lo (runtime/discovery.py: the default multicasts on the host's network)
    os.environ.setdefault("FITOROBOT_NAV_DISCOVERY", "loopback")
    samples: dict[str, list[float]] = {}
    ratios: dict[str, float] = {}
    for kind in ("inproc", *DDS_KINDS):
        s, r = _measure(kind, n_lat, n_thr)
        samples.update(s)
        ratios.update(r)
    for name in ("cmd_vel", "image_320x240"):
        a = samples.get(f"transport.dds.{name}.latency_one_way")
        b = samples.get(f"transport.inproc.{name}.latency_one_way")
        if a and b:
            ratios[f"transport.{name}.latency_median_dds_over_inproc"] = float(np.median(a) / max(np.median(b), 1e-9))
        c = samples.get(f"transport.dds_bare.{name}.latency_one_way")
        d = samples.get(f"transport.dds_graph_tf.{name}.latency_one_way")
        if c and d:
            ratios[f"transport.{name}.latency_median_graph_tf_over_bare"] = float(np.median(d) / max(np.median(c), 1e-9))
    return samples, ratios
