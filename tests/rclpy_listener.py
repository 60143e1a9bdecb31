"""A ROS 2 user's node, on the real rclpy (Fast DDS, the environment it is started with): spins
for SECONDS, subscribes to every topic it discovers with its rclpy message class and the QoS the
first writer offers, and writes what it saw as JSON. With ``--params NODE``, rclpy's parameter
client lists and gets every parameter of NODE and tries to set one (`ros2 param` does the same).

    python tests/rclpy_listener.py OUT.json SECONDS [--params controller] [--until N]

``--until N``: stop early once /odom has arrived and N nodes are listed (and, with --params,
the parameters were read).

Run by tests/test_jazzy_discovery.py inside network namespaces; the project is not imported
(fitorobot_msgs / tf2_msgs come from PYTHONPATH, as built by runtime/ros2_msgs.py).
"""

from __future__ import annotations

import importlib
import json
import sys
import time
from typing import Any

import rclpy
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import QoSProfile

SKIP = ("/rosout", "/parameter_events")


def message_class(type_name: str) -> Any:
    pkg, _, name = type_name.split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError):
        return None


def sample(topic: str, msg: Any) -> dict[str, Any]:
    if topic == "/odom":
        return {"frame_id": msg.header.frame_id, "child_frame_id": msg.child_frame_id,
                "x": msg.pose.pose.position.x, "stamp": msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec}
    if topic == "/cmd_vel":
        return {"v": msg.linear.x, "omega": msg.angular.z}
    return {}


def main(out_path: str, seconds: float, params_of: str | None, until: int | None = None) -> None:
    rclpy.init()
    node = rclpy.create_node("jazzy_user")
    t0 = time.monotonic()
    seen: dict[str, dict[str, Any]] = {}
    subs: list[Any] = []
    nodes: set[str] = set()
    types: dict[str, list[str]] = {}
    publishers: dict[str, int] = {}

    def subscribe(topic: str, type_name: str) -> None:
        cls = message_class(type_name)
        infos = node.get_publishers_info_by_topic(topic)
        if cls is None or not infos:
            return
        q = infos[0].qos_profile
        qos = QoSProfile(depth=10, reliability=q.reliability, durability=q.durability)
        row = seen.setdefault(topic, {"type": type_name, "count": 0, "first_s": None, "reliability": int(q.reliability),
                                      "durability": int(q.durability), "sample": {}})

        def on_msg(msg: Any) -> None:
            row["count"] += 1
            if row["first_s"] is None:
                row["first_s"] = round(time.monotonic() - t0, 3)
            row["sample"] = sample(topic, msg)

        subs.append(node.create_subscription(cls, topic, on_msg, qos))

    next_graph = 0.0
    params: dict[str, Any] = {}
    while time.monotonic() - t0 < seconds:
        rclpy.spin_once(node, timeout_sec=0.05)
        if time.monotonic() - t0 >= next_graph:
            next_graph += 0.5
            nodes |= {n for n, _ in node.get_node_names_and_namespaces() if not n.startswith("_")}
            for topic, tnames in node.get_topic_names_and_types():
                types[topic] = tnames
                publishers[topic] = max(publishers.get(topic, 0), node.count_publishers(topic))
                if topic not in seen and topic not in SKIP and len(tnames) == 1:
                    subscribe(topic, tnames[0])
            if params_of and params_of in nodes and not params:
                params = parameters(node, params_of)
            if until is not None and len(nodes - {"jazzy_user"}) >= until and (params or not params_of) and (
                    params_of or seen.get("/odom", {}).get("count", 0) > 0):
                break
    json.dump({"nodes": sorted(nodes - {"jazzy_user"}), "topics": types, "publishers": publishers, "seen": seen, "parameters": params}, open(out_path, "w"))
    node.destroy_node()
    rclpy.shutdown()


def plain(v: Any) -> Any:
    """rclpy gives arrays as array.array / sequences: JSON lists."""
    return v if isinstance(v, (str, bytes, bool, int, float)) or v is None else list(v)


def parameters(node: Any, target: str) -> dict[str, Any]:
    """list_parameters, get_parameters of every name, set_parameters of the first: what
    `ros2 param list / get / set` ask."""
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(node, target)
    if not client.wait_for_services(timeout_sec=30.0):
        return {"error": "services not ready"}

    def wait(fut: Any) -> Any:
        limit = time.monotonic() + 20.0
        while not fut.done() and time.monotonic() < limit:
            rclpy.spin_once(node, timeout_sec=0.05)
        return fut.result()

    names = list(wait(client.list_parameters()).result.names)
    values = wait(client.get_parameters(names)).values
    got = {n: plain(parameter_value_to_python(v)) for n, v in zip(names, values)}
    first = next(n for n in names if n != "use_sim_time")
    res = wait(client.set_parameters([Parameter(first, value=got[first])])).results[0]
    return {"values": got, "set": {"name": first, "successful": res.successful, "reason": res.reason}}


if __name__ == "__main__":
    argv = sys.argv[1:]
    opts: dict[str, str] = {}
    for flag in ("--params", "--until"):
        if flag in argv:
            i = argv.index(flag)
            opts[flag] = argv[i + 1]
            del argv[i:i + 2]
    main(argv[0], float(argv[1]), opts.get("--params"), int(opts["--until"]) if "--until" in opts else None)
