"""What the tests that drive a `launch --transport dds` from outside share.

:func:`dds_launch` starts ``python3 -m fitorobot_nav launch --transport dds ARGS`` on a
domain of its own (no other run on it: a shared domain mixes two runs' nodes), collects its
output lines, and opens a participant of the test's own on the loopback interface (no
multicast); on leaving, a launch still running is killed and its output read to the end.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
LOOPBACK = """<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface name="lo" multicast="false"/>
</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>
<MaxAutoParticipantIndex>64</MaxAutoParticipantIndex><Peers><Peer address="127.0.0.1"/></Peers></Discovery>
</Domain></CycloneDDS>"""


@dataclass
class DdsLaunch:
    """A running launch: its process, its output so far, its domain, the test's participant
    on that domain and a reliable keep-last-10 QoS (CDR v0, as rmw_cyclonedds writes)."""

    proc: subprocess.Popen[bytes]
    domain: int
    dp: Any = None
    qos: Any = None
    lines: list[str] = field(default_factory=list)

    def text(self) -> str:
        return "\n".join(self.lines)

    def tail(self, n: int = 30) -> str:
        return "\n".join(self.lines[-n:])


@contextlib.contextmanager
def dds_launch(args: Sequence[str]) -> Iterator[DdsLaunch]:
    from cyclonedds.core import DDSException, Policy, Qos
    from cyclonedds.domain import Domain, DomainParticipant

    from fitorobot_nav.runtime.dds import free_domain

    domain = free_domain(100, 230)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("CYCLONEDDS_URI", None)
    proc = subprocess.Popen([sys.executable, "-m", "fitorobot_nav", "launch", "--transport", "dds", *args],
                            stderr=subprocess.PIPE, stdout=subprocess.PIPE, env=env, cwd=ROOT)
    run = DdsLaunch(proc, domain)

    def read(stream: Any) -> None:
        for raw in iter(stream.readline, b""):
            run.lines.append(raw.decode("utf-8", "replace").rstrip())

    readers = [threading.Thread(target=read, args=(s,), daemon=True) for s in (proc.stderr, proc.stdout)]
    for t in readers:
        t.start()
    dom = None
    try:
        try:  # keep a reference: the configuration lives as long as the object
            dom = Domain(domain, LOOPBACK)
        except DDSException:  # free_domain's probe already configured it (the same loopback XML)
            dom = None
        run.dp = DomainParticipant(domain)
        run.qos = Qos(Policy.Reliability.Reliable(max_blocking_time=100_000_000), Policy.History.KeepLast(10),
                      Policy.DataRepresentation(use_cdrv0_representation=True))
        yield run
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for t in readers:
            t.join(timeout=5)
        del dom
