"""Where a sweep's tasks run: this process (``--jobs 1``), a local process pool
(``--jobs N``) or a Dask cluster (``--scheduler tcp://HOST:8786``, or ``local`` for a
:class:`distributed.LocalCluster` of N worker processes on 127.0.0.1). Every executor
calls the same task function on the same tasks and hands each result to ``on_result``
as it arrives; results depend on the task alone, so the executor and the number of
workers never change a number.

A Dask worker lost mid-run (its process killed, its machine gone) is retried by the
scheduler on another worker (up to ``distributed.scheduler.allowed-failures`` times, 3 by
default, then the run is recorded as failed with Dask's ``KilledWorker``); the number of
such re-runs is read from the scheduler and reported.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any

from fitorobot_nav.app.experiments.parallel import _worker_init, default_jobs, stop_pool
from fitorobot_nav.params import ConfigError

OnResult = Callable[[Any, dict[str, Any]], None]
# the same single-threaded BLAS/OpenMP in every worker as a Dask nanny gives its workers
# (distributed.nanny.pre-spawn-environ), so no executor runs different numeric kernels
WORKER_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
# A LocalCluster's workers (issue 29: the cluster was 40 % slower than the pool of as many
# processes; measured in CPU seconds, since this machine's wall clock is shared):
# - they are forked from this process, which has the stack and Dask imported, rather than
#   spawned (each spawned worker imported Dask and then the stack: 4-5 s of start-up against
#   0.6 s); on platforms without fork they are spawned as before. A forked worker keeps this
#   process's BLAS thread pool, so _SingleThreadedBlas limits it to one thread (threadpoolctl),
#   as pre-spawn-environ does for spawned ones;
# - they run without the statistical profiler, which samples the running task's stack every
#   10 ms from another thread of the worker and only feeds a dashboard (its GIL hand-overs and
#   stack walks made every run about 30 % dearer: 0.35-0.45 s of CPU per 1.2 s run), and with
#   the event-loop health check and the system monitor at a slower pace (20 ms and 0.5 s by default).
LOCAL_WORKER_CONFIG = {
    "distributed.worker.multiprocessing-method": "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn",
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "500ms",
    "distributed.admin.system-monitor.interval": "2s",
}


@dataclass
class ExecStats:
    executor: str
    workers: int
    lost_worker_retries: int = 0
    startup_s: float = 0.0  # starting the cluster and connecting (the local pool starts its workers lazily)


def describe(jobs: int | None, scheduler: str | None) -> str:
    if scheduler is None:
        n = jobs or default_jobs()
        return f"{n} job{'s' if n > 1 else ''}"
    return f"Dask {'LocalCluster' if scheduler == 'local' else scheduler}"


def check(jobs: int | None, scheduler: str | None) -> None:
    if jobs is not None and not 1 <= jobs <= 1024:
        raise ConfigError(f"--jobs {jobs} out of range [1, 1024]")
    if scheduler is not None and scheduler != "local" and "://" not in scheduler:
        raise ConfigError(f"--scheduler {scheduler!r}: must be 'local' or a scheduler address such as "
                          "tcp://HOST:8786")


def execute(fn: Callable[[Any], dict[str, Any]], tasks: Sequence[Any], on_result: OnResult,
            jobs: int | None = None, scheduler: str | None = None) -> ExecStats:
    check(jobs, scheduler)
    if scheduler is not None:
        return _dask(fn, tasks, on_result, jobs, scheduler)
    n = min(jobs or default_jobs(), max(1, len(tasks)))
    if n == 1:
        for t in tasks:
            on_result(t, fn(t))
        return ExecStats("local", 1)
    return _pool(fn, tasks, on_result, n)


def _pool(fn: Callable[[Any], dict[str, Any]], tasks: Sequence[Any], on_result: OnResult, n: int) -> ExecStats:
    saved = {k: os.environ.get(k) for k in WORKER_ENV}
    os.environ.update(WORKER_ENV)  # inherited by the spawned workers
    try:
        pool = ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_worker_init, initargs=(os.getpid(),))
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    try:
        pending: dict[Future[dict[str, Any]], Any] = {pool.submit(fn, t): t for t in tasks}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                t = pending.pop(f)
                on_result(t, f.result())  # the task function never raises; a dead pool does
    except BaseException:
        stop_pool(pool)
        raise
    pool.shutdown(wait=True)
    return ExecStats("local", n)


def _single_threaded_blas() -> Any:
    """A Dask worker plugin: BLAS / OpenMP on one thread in the worker (see LOCAL_WORKER_CONFIG)."""
    from distributed import WorkerPlugin

    class SingleThreadedBlas(WorkerPlugin):
        name = "fitorobot-single-threaded-blas"

        def setup(self, worker: Any) -> None:
            from threadpoolctl import threadpool_limits

            self._limits = threadpool_limits(limits=1)  # kept for the worker's life

    return SingleThreadedBlas()


def _suspicious_counts(keys: list[str]) -> Callable[..., dict[str, int]]:
    def count(dask_scheduler: Any) -> dict[str, int]:  # runs on the scheduler (cloudpickled by value)
        out = {}
        for k in keys:
            ts = dask_scheduler.tasks.get(k)
            if ts is not None:
                out[k] = int(getattr(ts, "suspicious", 0))
        return out
    return count


def _dask(fn: Callable[[Any], dict[str, Any]], tasks: Sequence[Any], on_result: OnResult, jobs: int | None,
          scheduler: str) -> ExecStats:
    import logging
    import time

    import dask
    from distributed import Client, LocalCluster, as_completed

    t0 = time.perf_counter()
    cluster = None
    if scheduler == "local":
        n = jobs or default_jobs()
        # loopback only: the scheduler, the workers and their nannies listen on 127.0.0.1, no dashboard;
        # the workers without what only a dashboard shows (LOCAL_WORKER_CONFIG, handed to them by
        # their nannies)
        with dask.config.set(LOCAL_WORKER_CONFIG):
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   dashboard_address=None, worker_dashboard_address=None, protocol="tcp",
                                   silence_logs=logging.ERROR)
        client = Client(cluster)
        client.register_plugin(_single_threaded_blas())
    else:
        try:
            client = Client(scheduler, timeout=30)
        except OSError as exc:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    futures: list[Any] = []
    try:
        workers = len(client.scheduler_info().get("workers", {}))
        startup = time.perf_counter() - t0
        by_key: dict[Any, Any] = {}
        for t in tasks:
            f = client.submit(fn, t, key=f"fitorobot-run-{t.key}", pure=False)
            futures.append(f)
            by_key[f.key] = t
        for f in as_completed(futures):
            t = by_key[f.key]
            try:
                rec = f.result()
            except Exception as exc:  # KilledWorker after the allowed re-runs: recorded, the sweep goes on
                rec = {"status": "failed", "error": f"{type(exc).__name__}: {' '.join(str(exc).split())[:600]}",
                       "figures": {}, "key": t.key, "seed": t.seed, "cell": t.cell, "task_wall_s": 0.0}
            on_result(t, rec)
        counts = client.run_on_scheduler(_suspicious_counts([f.key for f in futures])) if futures else {}
        return ExecStats("dask", workers, int(sum(counts.values())), startup)
    finally:
        if futures:
            client.cancel(futures)
        client.close()
        if cluster is not None:
            cluster.close()
