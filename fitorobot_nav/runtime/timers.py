"""The timer heap and the spin loop of the networked transports (dds, rclpy), written once.

The in-process transport keeps its own (one clock it advances itself, no wall time). Here a
transport runs on wall time or on sim time from /clock: on sim time a late clock is caught
up step by step, each missed period firing at its own due time (as the in-process executor
does), with what arrived meanwhile delivered between the steps at that step's time; on
wall time missed periods are skipped, as rcl's timers do.
"""

from __future__ import annotations

import heapq
import time
from collections.abc import Callable

from fitorobot_nav.runtime.api import PeriodicTimer

NS = 1_000_000_000


class TimerHeap:
    """Timers in (due, creation) order, and the due time of the step firing now
    (``firing_ns``: what the transport's clock reads inside a timer's step; None outside)."""

    __slots__ = ("_heap", "_seq", "firing_ns")

    def __init__(self) -> None:
        self._heap: list[tuple[int, int, PeriodicTimer]] = []
        self._seq = 0
        self.firing_ns: int | None = None

    def add(self, timer: PeriodicTimer, now_ns: int) -> None:
        heapq.heappush(self._heap, (now_ns + timer.period_ns, self._seq, timer))
        self._seq += 1

    def next_due_ns(self) -> int | None:
        return self._heap[0][0] if self._heap else None

    def clear(self) -> None:
        self._heap.clear()

    def fire_due(self, sim: bool, sim_ns: Callable[[], int], deliver: Callable[[], object],
                 stopped: Callable[[], bool]) -> int:
        """Fire every due timer; returns how many fired. ``sim``: on sim time (``sim_ns()``,
        read afresh at each step, since ``deliver`` may take a newer /clock), else wall
        time; ``deliver``: hand over what has arrived (run between sim-time steps)."""
        fired = 0
        heap = self._heap
        self.firing_ns = None
        try:
            while heap and not stopped():
                due, seq, timer = heap[0]
                if timer._canceled:
                    heapq.heappop(heap)
                    continue
                now = sim_ns() if sim else time.time_ns()
                if due > now:
                    break
                heapq.heappop(heap)
                if sim:
                    self.firing_ns = due  # held through the delivery after the step
                timer.callback()
                fired += 1
                nxt = due + timer.period_ns
                if not sim and nxt <= now:  # wall time: skip missed periods, like rcl
                    nxt = now + timer.period_ns - (now - due) % timer.period_ns
                if not timer._canceled:
                    heapq.heappush(heap, (nxt, seq, timer))
                if sim:
                    deliver()  # what arrived before the next due step, at this step's time
        finally:
            self.firing_ns = None
        return fired


def spin_until(name: str, t_end: float, now_ns: Callable[[], int], spin_once: Callable[[float], object],
               stopped: Callable[[], bool], progress: Callable[[float], None] | None = None,
               wall_timeout_s: float | None = None) -> None:
    """Spin (``spin_once(0.05)``) until the clock ``now_ns()`` reaches ``t_end``, or the
    transport stops, or ``wall_timeout_s`` of wall time pass (TimeoutError naming ``name``)."""
    end_ns = round(t_end * NS)
    limit = None if wall_timeout_s is None else time.monotonic() + wall_timeout_s
    while not stopped() and now_ns() < end_ns:
        if limit is not None and time.monotonic() > limit:
            raise TimeoutError(f"{name}: clock at {now_ns() / NS:.3f} s, t_end {t_end} s not reached in {wall_timeout_s} s")
        spin_once(0.05)
        if progress is not None:
            progress(now_ns() / NS)
