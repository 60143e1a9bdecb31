"""One exit-code table for every command (run, launch, replay, node, design, experiment).

| code | meaning |
|---|---|
| 0 | ok: the work finished and its result is a measurement |
| 1 | failed: a node died, hung or was duplicated, another run shares the domain, no results |
| 2 | bad input: an option, a parameter, a file, the environment (one line names it) |
| 3 | finished but not trustworthy: a run ``degraded`` (stale inputs), a bag damaged or incomplete, messages lost or undecodable |
| 4 | finished, the goal not reached: the navigation outcome ``failed_to_make_progress`` or ``timed_out`` (Nav2's checkers) |
| 130 | interrupted (Ctrl-C) |
| 143 | terminated (SIGTERM) |
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_DEGRADED = 3
EXIT_GOAL_NOT_REACHED = 4
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143

#: a run's status (summary.json "status") -> its exit code
STATUS_EXIT = {"ok": EXIT_OK, "degraded": EXIT_DEGRADED, "failed": EXIT_FAILED, "interrupted": EXIT_INTERRUPTED,
               "terminated": EXIT_TERMINATED,
               "failed_to_make_progress": EXIT_GOAL_NOT_REACHED, "timed_out": EXIT_GOAL_NOT_REACHED}
