"""--foxglove: a plain WebSocket client speaking the published Foxglove WebSocket protocol
(subprotocol foxglove.sdk.v1, the SDK's name for foxglove.websocket.v1: JSON serverInfo/advertise/subscribe, binary message data = opcode 1,
uint32 subscription id, uint64 log time, payload) receives /odom and a camera frame during a
run and decodes them with rosbags' Jazzy store (not our CDR); the run's numbers do not
change with the view on (same seed, same summary)."""

import json
import struct
import threading
import time
from typing import Any

from fitorobot_nav.app.launch import RunOptions, run

TIMING = ("wall_time_s", "compute")  # wall-clock measurements, not the run's numbers


def _numbers(summary: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in summary.items() if k not in TIMING and k != "controller_diagnostics_max"} | {
        "diag": {k: v for k, v in summary.get("controller_diagnostics_max", {}).items() if not k.endswith("_ms")}}


class Listener:
    """The server's side: sets ``event`` once the client has subscribed to every wanted topic."""

    def __init__(self, want: tuple[str, ...], event: threading.Event) -> None:
        self.want, self.event, self.seen = set(want), event, set()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.seen.add(channel.topic)
        if self.want <= self.seen:
            self.event.set()


class Client(threading.Thread):
    """A Foxglove WebSocket client: subscribes to ``want`` as their channels are advertised,
    keeps every message's (log time, payload). ``statuses``: the server's status messages
    (errors such as an unknown channel id). A connection on which a wanted channel has not been
    advertised, or has delivered nothing, ``RETRY_S`` after its subscription is closed and made
    again, as the Foxglove app reconnects (``reconnects`` counts them): in CI (2 of 4 full runs on
    22 Dec) a wanted subscription never reached the server's listener on a loaded machine, never
    reproduced here; the tests' assertions on what arrives are unchanged by a retry."""

    RETRY_S = 10.0
    ATTEMPTS = 4

    def __init__(self, url: str, want: tuple[str, ...], counts: dict[str, int]) -> None:
        super().__init__(daemon=True)
        self.url, self.want, self.counts = url, want, counts
        self.got: dict[str, list[tuple[int, bytes]]] = {t: [] for t in want}
        self.channels: dict[str, dict[str, Any]] = {}
        self.statuses: list[str] = []
        self.reconnects = 0
        self.connected = threading.Event()  # the server's first message (serverInfo) arrived
        self.done = threading.Event()
        self.error: BaseException | None = None

    def diagnostics(self) -> dict[str, Any]:
        """What a failing assertion shows: channels seen, counts, the server's statuses, retries."""
        return {"channels": sorted(self.channels), "got": {t: len(v) for t, v in self.got.items()},
                "statuses": self.statuses[-5:], "reconnects": self.reconnects, "error": repr(self.error)}

    def run(self) -> None:
        from websockets.sync.client import connect

        limit = time.monotonic() + 300  # a guard, not a speed assertion (a loaded machine: minutes)
        try:
            for attempt in range(self.ATTEMPTS):
                with connect(self.url, subprotocols=["foxglove.sdk.v1"], open_timeout=20) as ws:
                    if not self._session(ws, limit, last=attempt == self.ATTEMPTS - 1):
                        return
                self.reconnects += 1
        except BaseException as exc:  # reported by the test
            self.error = exc
            self.done.set()

    def _session(self, ws: Any, limit: float, last: bool) -> bool:
        """One connection; True: retry on a new one."""
        subs: dict[int, str] = {}
        since: dict[str, float] = {}  # wanted topic -> when it was subscribed
        while not self.done.is_set() and time.monotonic() < limit:
            if not last and self._stuck(since):
                return True
            try:
                frame = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            self.connected.set()
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    for ch in msg["channels"]:
                        self.channels[ch["topic"]] = ch
                    new = [t for t in self.want if t in self.channels and t not in subs.values()]
                    if new:
                        req = [{"id": len(subs) + k + 1, "channelId": self.channels[t]["id"]} for k, t in enumerate(new)]
                        subs.update({r["id"]: t for r, t in zip(req, new)})
                        since.update({t: time.monotonic() for t in new})
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": req}))
                elif msg.get("op") == "status":
                    self.statuses.append(str(msg.get("message")))
                continue
            if frame[0] == 1:  # message data
                sid, log_time = struct.unpack_from("<IQ", frame, 1)
                self.got[subs[sid]].append((log_time, bytes(frame[13:])))
                if all(len(self.got[t]) >= n for t, n in self.counts.items()):
                    self.done.set()
        return False

    def _stuck(self, since: dict[str, float]) -> bool:
        """A needed topic (one of ``counts``) silent ``RETRY_S`` after its subscription, or not
        advertised ``RETRY_S`` after this connection's first subscription."""
        if not since:
            return False
        now, first = time.monotonic(), min(since.values())
        return any(not self.got[t] and now - since.get(t, first) > self.RETRY_S for t in self.counts)


def test_foxglove_client_receives_odom_and_a_camera_frame_and_the_run_is_unchanged() -> None:
    from rosbags.typesys import Stores, get_typestore

    from fitorobot_nav.reporting.foxglove_view import FoxgloveView

    subscribed = threading.Event()

    opts = RunOptions(duration=2.0, seed=3)
    baseline = run(opts).summary
    listener = Listener(("/odom", "/groundcam/image_raw"), subscribed)
    view = FoxgloveView(port=0, server_listener=listener)  # port 0: any free port
    client = Client(view.url, ("/odom", "/groundcam/image_raw"), {"/odom": 20, "/groundcam/image_raw": 2})
    client.start()
    # a channel made while the client's handshake is under way can miss both the snapshot the
    # server advertises on connect and the live advertise (seen under load: the subscription
    # never came); the run's channels are made after the client is in
    assert client.connected.wait(120), client.diagnostics()

    def wait_for_the_client(bus: Any) -> None:  # the run starts once the client listens
        assert subscribed.wait(120), (sorted(listener.seen), client.diagnostics())

    try:
        with_view = run(opts, bus_hooks=[view.attach, wait_for_the_client]).summary
        assert client.done.wait(120), client.diagnostics()
    finally:
        view.close()
    assert client.error is None, client.diagnostics()
    assert _numbers(with_view) == _numbers(baseline)  # the view only reads

    store = get_typestore(Stores.ROS2_JAZZY)
    ch = client.channels["/odom"]
    assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == ("cdr", "nav_msgs/msg/Odometry", "ros2msg")
    odoms = [(t, store.deserialize_cdr(b, "nav_msgs/msg/Odometry")) for t, b in client.got["/odom"]]
    assert all(o.header.frame_id == "odom" and o.child_frame_id == "base_link" for _, o in odoms)
    # log time = the simulated time of delivery = the message's stamp here
    assert all(t == o.header.stamp.sec * 10**9 + o.header.stamp.nanosec for t, o in odoms)
    assert odoms[-1][1].pose.pose.position.x != odoms[0][1].pose.pose.position.x  # the robot moved
    img = store.deserialize_cdr(client.got["/groundcam/image_raw"][0][1], "sensor_msgs/msg/Image")
    assert (img.encoding, img.height, img.width, img.step, img.header.frame_id) == ("mono8", 240, 320, 320, "groundcam")
    assert len(img.data) == 240 * 320 and 10 < float(img.data.mean()) < 245  # a textured ground, not blank
    assert view.sent >= 22


def test_replay_view_serves_the_played_camera_and_the_replayed_estimate(tmp_path: Any) -> None:
    from functools import partial

    from rosbags.typesys import Stores, get_typestore

    from fitorobot_nav.app.replay import ReplayOptions, replay
    from fitorobot_nav.reporting.foxglove_view import FoxgloveView, bag_topics

    bag = tmp_path / "r.mcap"
    run(RunOptions(duration=1.5), record=bag)
    subscribed = threading.Event()

    listener = Listener(("/replay/odom", "/groundcam/image_raw"), subscribed)
    view = FoxgloveView(port=0, server_listener=listener)
    client = Client(view.url, ("/replay/odom", "/groundcam/image_raw"), {"/replay/odom": 10, "/groundcam/image_raw": 2})
    client.start()
    # a channel made while the client's handshake is under way can miss both the snapshot the
    # server advertises on connect and the live advertise (seen under load: the subscription
    # never came); the run's channels are made after the client is in
    assert client.connected.wait(120), client.diagnostics()

    def wait_for_the_client(bus: Any) -> None:  # the replay starts once the client listens
        assert subscribed.wait(120), (sorted(listener.seen), client.diagnostics())

    try:
        res = replay(ReplayOptions(bag=bag, rate=None),
                     bus_hooks=[partial(view.attach, also=bag_topics(bag)), wait_for_the_client])
        assert client.done.wait(120), client.diagnostics()
    finally:
        view.close()
    assert client.error is None, client.diagnostics()
    assert res.summary["reproduction"]["odom"]["identical"]  # the view changed nothing
    store = get_typestore(Stores.ROS2_JAZZY)
    o = store.deserialize_cdr(client.got["/replay/odom"][-1][1], "nav_msgs/msg/Odometry")
    img = store.deserialize_cdr(client.got["/groundcam/image_raw"][0][1], "sensor_msgs/msg/Image")
    assert o.header.frame_id == "odom" and (img.height, img.width) == (240, 320)
