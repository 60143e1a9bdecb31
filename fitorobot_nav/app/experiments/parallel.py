"""Run an experiment's independent runs on every core.

    from fitorobot_nav.app.experiments.parallel import run_tasks

    def one_run(task: MyTask) -> dict:          # a top-level function (picklable)
        r = run(RunOptions(...task...))
        return {...plain data...}

    results = run_tasks(one_run, tasks, jobs=jobs, desc="my experiment", quiet=quiet)

``results[i]`` is ``one_run(tasks[i])``, in task order, whatever ``jobs`` is: every run
derives its randomness from its own task (seed), so ``--jobs N`` gives the same results
as ``--jobs 1``. Workers are separate processes (``spawn``: no state is inherited, so the
function and its tasks must be picklable, i.e. top-level functions and plain data or
frozen dataclasses). One progress bar counts the finished runs of the whole call; to have
one bar for a whole experiment, build all its tasks first and call ``run_tasks`` once.
Experiments take ``jobs: int | None = None`` in ``main`` and pass it on; the CLI's
``experiment --jobs N`` reaches every ``main`` that accepts it.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")


def default_jobs() -> int:
    """The number of cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)


def _worker_init(parent_pid: int | None = None) -> None:
    # Ctrl-C is the parent's to handle: it cancels the pool; workers must not print tracebacks
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ.setdefault("MPLBACKEND", "Agg")
    die_with_parent(parent_pid)


def die_with_parent(parent_pid: int | None = None) -> None:
    """A worker ends with its parent, however the parent ends (SIGKILL, a crash: issue 27 row
    11 found a bench's workers running 30 min after a `timeout`): Linux's PR_SET_PDEATHSIG
    sends this process SIGTERM when the parent goes; a parent already gone ends it now."""
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG = 1 (linux/prctl.h)
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        return
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)


def run_tasks(fn: Callable[[T], R], tasks: Sequence[T], jobs: int | None = None, desc: str = "runs",
              quiet: bool = False) -> list[R]:
    """``[fn(t) for t in tasks]`` on ``jobs`` worker processes (None: every core)."""
    from tqdm import tqdm

    n_jobs = min(default_jobs() if jobs is None else jobs, max(len(tasks), 1))
    if n_jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    bar = tqdm(total=len(tasks), desc=f"{desc} ({n_jobs} job{'s' if n_jobs > 1 else ''})", unit="run",
               file=sys.stderr, disable=quiet or None)
    try:
        if n_jobs == 1:
            out = []
            for t in tasks:
                out.append(fn(t))
                bar.update(1)
            return out
        return _run_pool(fn, tasks, n_jobs, bar)
    finally:
        bar.close()


def _run_pool(fn: Callable[[T], R], tasks: Sequence[T], n_jobs: int, bar: Any) -> list[R]:
    results: dict[int, R] = {}
    pool = ProcessPoolExecutor(max_workers=n_jobs, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_worker_init, initargs=(os.getpid(),))
    try:
        pending: dict[Future[R], int] = {pool.submit(fn, t): k for k, t in enumerate(tasks)}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                k = pending.pop(f)
                results[k] = f.result()  # a worker's exception propagates here, as with jobs=1
                bar.update(1)
    except BaseException:
        stop_pool(pool)  # Ctrl-C or a failed run: stop the workers now rather than finish the queue
        raise
    pool.shutdown(wait=True)
    return [results[k] for k in range(len(tasks))]


def stop_pool(pool: Any) -> None:
    """Stop a ProcessPoolExecutor's workers now (terminate them, drop the queue): what Ctrl-C or
    a failed task needs, where ``shutdown`` alone would wait for the running tasks."""
    for p in list(getattr(pool, "_processes", {}).values()):
        p.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
