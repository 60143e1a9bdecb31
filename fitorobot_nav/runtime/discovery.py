"""Discovery configuration as ROS 2 Jazzy builds it, for the DDS backend.

Jazzy's switches are read as rcl reads them [ros2/rcl@jazzy: rcl/src/rcl/discovery_options.c,
init.c] and turned into Cyclone XML exactly as rmw_cyclonedds_cpp does
[ros2/rmw_cyclonedds@jazzy: rmw_cyclonedds_cpp/src/rmw_node.cpp, check_create_domain]:

- ``ROS_AUTOMATIC_DISCOVERY_RANGE``: SUBNET (rcl's default when empty), LOCALHOST, OFF,
  SYSTEM_DEFAULT; any other value: rcl warns and assumes LOCALHOST (so do we, on stderr);
- ``ROS_STATIC_PEERS``: ';'-separated addresses, read unless the range is OFF; used with
  SUBNET and LOCALHOST, ignored (with rmw's warning) for SYSTEM_DEFAULT and OFF;
- the deprecated ``ROS_LOCALHOST_ONLY=1`` wins over both (LOCALHOST, no peers), as in rcl;
- the fragment, then ``,`` and the value of ``CYCLONEDDS_URI`` (may be empty) appended.

Our default is Jazzy's: when none of the three ROS variables is set, the configuration is the
one rmw_cyclonedds builds for a default Jazzy node (SUBNET: multicast discovery on the
interface Cyclone picks, participant index auto, up to 32), so a default Jazzy node on the
same host or the same subnet (Fast DDS or Cyclone) sees our nodes, as it sees another default
Jazzy node (docs/runtime.md, "On a user's network"). With only ``CYCLONEDDS_URI`` set, that
configuration alone is used. ``FITOROBOT_NAV_DISCOVERY=loopback`` (the project's switch, below
the ROS variables) keeps every participant on ``lo`` without multicast (``LOOPBACK_CONFIG`` in
runtime/dds.py): the test suite and the benches set it, so they never multicast on a host's
network.

One addition to rmw's text, in every configuration we build: ``Discovery/InitialLocatorPruneDelay``
1 h (:data:`KEEP_INITIAL_PEERS`). Cyclone 11 stops announcing itself to an initial peer
(``127.0.0.1``, a static peer) that has not answered within 30 s; Jazzy's Cyclone 0.10.5 has no
such pruning and keeps announcing, so without it a Jazzy node started 30 s after our launch
never found it (measured, issue 30). And one for LOCALHOST without static peers: our
participants on 127.0.0.1 only (:data:`LOOPBACK_INTERFACE`). rmw's LOCALHOST text leaves the
interface to Cyclone, which advertises the host's LAN address; a Fast DDS peer on LOCALHOST
(rmw_fastrtps: shared memory and UDP on localhost) never reached it (measured in a namespace
with lo and a veth: 0 /cmd_vel of ours in 10 s; pinned to 127.0.0.1: 90, tests/test_jazzy_discovery.py).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass

RANGES = ("SUBNET", "LOCALHOST", "OFF", "SYSTEM_DEFAULT")
RANGE_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"
PEERS_ENV = "ROS_STATIC_PEERS"
LOCALHOST_ONLY_ENV = "ROS_LOCALHOST_ONLY"
PROJECT_ENV = "FITOROBOT_NAV_DISCOVERY"
PROJECT_VALUES = ("loopback", "jazzy")
#: Cyclone 11 prunes unanswered initial locators after 30 s; 0.10.5 (Jazzy's) never does
KEEP_INITIAL_PEERS = ("<CycloneDDS><Domain><Discovery><InitialLocatorPruneDelay>3600 s</InitialLocatorPruneDelay>"
                      "</Discovery></Domain></CycloneDDS>")
#: LOCALHOST without static peers: our participants on the loopback interface only
LOOPBACK_INTERFACE = ("<CycloneDDS><Domain><General><Interfaces><NetworkInterface address=\"127.0.0.1\"/></Interfaces>"
                      "</General></Domain></CycloneDDS>")
#: rmw_discovery_options.h RMW_DISCOVERY_OPTIONS_STATIC_PEERS_MAX_LENGTH (incl. the NUL)
STATIC_PEER_MAX_LENGTH = 256


@dataclass(frozen=True)
class DiscoveryOptions:
    """rmw_discovery_options_t: the range and the static peers."""

    automatic_discovery_range: str
    static_peers: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.automatic_discovery_range not in RANGES:
            raise ValueError(f"automatic_discovery_range={self.automatic_discovery_range!r} is not one of {', '.join(RANGES)}")


def _warn(message: str) -> None:
    print(f"[WARN] [rcl]: {message}", file=sys.stderr, flush=True)


def options_from_environment(env: Mapping[str, str]) -> DiscoveryOptions | None:
    """The discovery options a Jazzy rcl_init reads from ``env``; None when none of
    ROS_AUTOMATIC_DISCOVERY_RANGE, ROS_STATIC_PEERS, ROS_LOCALHOST_ONLY is set (our default)."""
    raw_range = env.get(RANGE_ENV)
    raw_peers = env.get(PEERS_ENV)
    localhost_only = env.get(LOCALHOST_ONLY_ENV)
    if raw_range is None and raw_peers is None and localhost_only is None:
        return None
    if localhost_only == "1":  # rcl_get_localhost_only: "1" enabled; it overrides range and peers
        _warn(f"{LOCALHOST_ONLY_ENV} is deprecated but still honored if it is enabled. "
              f"Use {RANGE_ENV} and {PEERS_ENV} instead.")
        return DiscoveryOptions("LOCALHOST")
    value = raw_range or ""
    if value == "":
        rng = "SUBNET"
    elif value in RANGES:
        rng = value
    else:
        _warn(f"Invalid value '{value}' specified for '{RANGE_ENV}' (allowed: {', '.join(RANGES)}), "
              f"assuming localhost only")
        rng = "LOCALHOST"
    peers: list[str] = []
    if rng != "OFF":
        for p in (raw_peers or "").split(";"):
            if not p:
                continue  # rcutils_split drops empty fields
            if len(p) > STATIC_PEER_MAX_LENGTH - 1:
                _warn(f"Static peer {p} specified to '{PEERS_ENV}' is too long "
                      f"(maximum of {STATIC_PEER_MAX_LENGTH - 1}); skipping")
                continue
            peers.append(p)
    return DiscoveryOptions(rng, tuple(peers))


def rmw_cyclonedds_config(options: DiscoveryOptions, cyclonedds_uri: str = "") -> str:
    """The configuration string check_create_domain passes to dds_create_domain."""
    rng = options.automatic_discovery_range
    if rng == "SUBNET":
        localhost_peer, add_peers, no_multicast = False, True, False
    elif rng == "SYSTEM_DEFAULT":
        localhost_peer, add_peers, no_multicast = False, False, False
        if options.static_peers:
            _warn(f"check_create_domain: {len(options.static_peers)} static peers were specified, but discovery "
                  "is set to use the RMW implementation default, so these static peers will be ignored.")
    elif rng == "LOCALHOST":
        localhost_peer, add_peers, no_multicast = True, True, True
    else:  # OFF
        localhost_peer, add_peers, no_multicast = False, False, True
        if options.static_peers:
            _warn(f"check_create_domain: {len(options.static_peers)} static peers were specified, but discovery "
                  "is turned off, so these static peers will be ignored.")
    config = ""
    if localhost_peer or add_peers or no_multicast:
        config = "<CycloneDDS><Domain>"
        if no_multicast:
            config += "<General><AllowMulticast>false</AllowMulticast></General>"
        if no_multicast and not localhost_peer and not add_peers:
            # OFF: a tag no other process has (it holds the pid), no participant index limit
            config += "<Discovery><ParticipantIndex>none</ParticipantIndex>"
            config += f"<Tag>ros_discovery_off_{os.getpid()}</Tag>"
        else:
            config += "<Discovery><ParticipantIndex>auto</ParticipantIndex>"
            config += "<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>"
        if (add_peers and options.static_peers) or localhost_peer:
            config += "<Peers>"
            if localhost_peer:
                config += '<Peer address="localhost"/>'
            for p in (options.static_peers if add_peers else ()):
                config += f'<Peer address="{p}"/>'
            config += "</Peers>"
        config += "</Discovery></Domain></CycloneDDS>,"
    return config + cyclonedds_uri


def _with_kept_peers(config: str, extra: str = KEEP_INITIAL_PEERS) -> str:
    """``config`` (fragments separated by commas, the last may be CYCLONEDDS_URI's value) with
    ``extra`` before the user's part, so an explicit setting still wins."""
    head, sep, uri = config.rpartition("</CycloneDDS>,")
    if sep:
        return f"{head}</CycloneDDS>,{extra},{uri}"
    return f"{extra},{config}" if config else extra


def domain_config(env: Mapping[str, str], loopback_config: str) -> str | None:
    """The Cyclone configuration for our participants: rmw's for Jazzy's switches (none set:
    Jazzy's default, SUBNET), our loopback one with ``FITOROBOT_NAV_DISCOVERY=loopback``, or
    None (Cyclone reads CYCLONEDDS_URI itself) when only that is set; initial peers are kept
    (:data:`KEEP_INITIAL_PEERS`) in every configuration we build."""
    from fitorobot_nav.params import ConfigError

    options = options_from_environment(env)
    if options is not None:
        extra = KEEP_INITIAL_PEERS
        if options.automatic_discovery_range == "LOCALHOST" and not options.static_peers:
            extra += "," + LOOPBACK_INTERFACE  # a Fast DDS LOCALHOST peer reaches only 127.0.0.1 locators
        return _with_kept_peers(rmw_cyclonedds_config(options, env.get("CYCLONEDDS_URI", "")), extra)
    if env.get("CYCLONEDDS_URI"):
        return None
    project = env.get(PROJECT_ENV, "jazzy") or "jazzy"
    if project not in PROJECT_VALUES:
        raise ConfigError(f"{PROJECT_ENV}={project!r} is not one of {', '.join(PROJECT_VALUES)}")
    if project == "loopback":
        return _with_kept_peers(loopback_config)
    return _with_kept_peers(rmw_cyclonedds_config(DiscoveryOptions("SUBNET")))
