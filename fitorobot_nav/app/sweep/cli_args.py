"""The ``sweep`` command's options (registered by cli.build_parser)."""

from __future__ import annotations

import argparse
from typing import Any


def add_sweep_parser(sub: Any, fmt: type[argparse.HelpFormatter]) -> argparse.ArgumentParser:
    s = sub.add_parser("sweep", help="Monte-Carlo sweep of a spec's cells and seeds, with confidence intervals",
                       formatter_class=fmt,
                       description="Runs every cell of SPEC.yaml (factors crossed, or listed cells) on every seed, "
                                   "one simulation per task, and writes per-run tables, per-cell means with 95 % "
                                   "bootstrap intervals and paired comparisons. See docs/sweeps.md; shipped specs "
                                   "are in config/sweeps/.",
                       epilog="Exit status: 0 ok; 2 bad spec or option; 3 finished, but some runs failed (their "
                              "errors are in the tables; runs.csv 'reason' says why a run failed or is degraded); "
                              "130 interrupted, 143 terminated (finished runs stay in the store: rerun with --resume; "
                              "the worker processes end with the command).")
    s.add_argument("spec", metavar="SPEC.yaml", help="the sweep spec (docs/sweeps.md)")
    s.add_argument("--out", default="out/sweep",
                   help="output folder, replaced as a whole when the sweep ends: only a new or empty folder, or one "
                        "an earlier run of ours wrote (its .fitorobot-nav-output marker), is accepted; anything else "
                        "is refused with exit 2 before any run")
    s.add_argument("--jobs", type=int, default=None,
                   help="worker processes, >= 1 (None: every core); with --scheduler local: the LocalCluster's "
                        "workers. Results are identical whatever the executor")
    s.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on a Dask cluster: tcp://HOST:8786 (a running `dask scheduler`), or local (a "
                        "LocalCluster of --jobs workers on 127.0.0.1)")
    s.add_argument("--resume", action="store_true",
                   help="skip the runs already in the run store (failed ones are run again)")
    s.add_argument("--store", default=None, metavar="DIR",
                   help="the per-run store (None: OUT.runs beside the output folder)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    return s
