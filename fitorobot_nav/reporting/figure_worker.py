"""Draw a run's figures in helper processes that import matplotlib while the run simulates.

Importing matplotlib (about 0.4 s) and drawing the three PNGs (about 0.4 s) would double the
default run's wall time. One helper, forked before the simulation, imports matplotlib and
draws a throw-away figure on the other core while the run simulates, then forks one more
helper per further figure (copies with matplotlib loaded, so the import is paid once); at
the end they draw the figures in parallel, one figure each:

    figs = BackgroundFigures()            # before the simulation
    ... simulate, write and print the summary ...
    paths = figs.draw(table, out_dir, title)   # the figures, drawn by the helpers
    figs.close()

Without ``fork``, or if a helper fails to start or dies, its figures are drawn in this process.
"""

from __future__ import annotations

import gc
import multiprocessing
import os
import signal
from collections.abc import Mapping, Sequence
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

# plots.RUN_FIGURES' names in its order (this module must not import matplotlib: a test checks
# they agree), one helper each (drawing times measured: errors 0.14 s, track speeds 0.14 s,
# trajectory 0.10 s; three helpers on two cores end about 0.1 s sooner than two)
FIGURE_NAMES = ("trajectory.png", "errors.png", "track_speeds.png")
GROUPS: tuple[tuple[str, ...], ...] = (("errors.png",), ("track_speeds.png",), ("trajectory.png",))


def _answer(conn: Connection) -> None:
    from fitorobot_nav.reporting.plots import plot_run

    try:
        table, out_dir, title, names = conn.recv()
    except EOFError:  # the run ended without figures
        return
    try:
        conn.send((True, [str(p) for p in plot_run(table, Path(out_dir), title, names)]))
    except OSError as exc:  # a full disk: raised as an OSError in the parent (the output folder names the file)
        conn.send((False, ("OSError", exc.errno, exc.strerror, exc.filename)))
    except Exception as exc:  # reported to the parent, which raises it
        conn.send((False, f"{type(exc).__name__}: {exc}"))


def _serve(conns: Sequence[Connection], parents: Sequence[Connection]) -> None:
    """The first helper: imports matplotlib, then forks one copy of itself per further group."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it ends this process
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # the parent's terminate() ends it quietly
    # SIGTERM was blocked across the fork (BackgroundFigures): one sent before this point (a bad
    # --config ends the run at once) was held, not run through the parent's handler, which
    # printed a "Terminated" traceback from the helper (issue 27 row 22); now it ends it quietly
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
    for conn in parents:  # the parent's ends, inherited by fork: closed, so that the parent's
        conn.close()  # close() reaches every helper as an end of file (no helper outlives it)
    gc.freeze()  # the parent's objects stay shared: no copy-on-write from this process's collector
    from fitorobot_nav.reporting.plots import warm_up  # the slow part, overlapping the simulation

    warm_up()
    children = []
    for k in range(1, len(conns)):
        pid = os.fork()
        if pid == 0:  # a further helper: serves its group only
            for j, conn in enumerate(conns):
                if j != k:
                    conn.close()
            try:
                _answer(conns[k])
            finally:
                os._exit(0)
        children.append(pid)
    for conn in conns[1:]:
        conn.close()
    _answer(conns[0])
    for pid in children:
        os.waitpid(pid, 0)


class BackgroundFigures:
    def __init__(self) -> None:
        self.groups = GROUPS
        self._proc: Any = None
        self._conns: list[Connection | None] = [None] * len(self.groups)
        if "fork" not in multiprocessing.get_all_start_methods():
            return
        ctx = multiprocessing.get_context("fork")
        pipes = [ctx.Pipe() for _ in self.groups]
        held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})  # inherited by the helper: see _serve
        try:
            self._proc = ctx.Process(target=_serve, args=([p[1] for p in pipes], [p[0] for p in pipes]),
                                     daemon=True)
            self._proc.start()
            self._conns = [p[0] for p in pipes]
        except OSError:
            self._proc = None
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, held)
        for p in pipes:
            p[1].close()

    def draw(self, table: Mapping[str, np.ndarray], out_dir: Path, title: str) -> list[Path]:
        """The figures of every group, in plots.RUN_FIGURES order."""
        data = {k: np.asarray(v) for k, v in table.items()}
        pending: list[tuple[tuple[str, ...], Connection]] = []
        local: list[str] = []
        for names, conn in zip(self.groups, self._conns):
            if conn is None:  # no helper (no fork)
                local += names
                continue
            try:
                conn.send((data, str(out_dir), title, names))
                pending.append((names, conn))
            except OSError:  # the helper died
                local += names
        done: list[Path] = []
        for names, conn in pending:
            try:
                ok, res = conn.recv()
            except (EOFError, OSError):  # the helper died: draw its figures here
                local += names
                continue
            if not ok:
                if isinstance(res, tuple) and res[0] == "OSError":
                    raise OSError(*res[1:])
                raise RuntimeError(f"drawing the figures failed: {res}")
            done += [Path(p) for p in res]
        if local:
            from fitorobot_nav.reporting.plots import plot_run

            done += plot_run(data, out_dir, title, local)
        order = {n: k for k, n in enumerate(FIGURE_NAMES)}
        return sorted(done, key=lambda p: order.get(p.name, len(order)))

    def close(self) -> None:
        for conn in self._conns:
            if conn is not None:
                conn.close()  # a helper still waiting for figures reads EOF and ends
        self._conns = [None] * len(self.groups)
        if self._proc is not None:
            self._proc.join(timeout=5)
            if self._proc.is_alive():
                self._proc.terminate()
            self._proc = None

    def __enter__(self) -> BackgroundFigures:
        return self

    def __exit__(self, *exc: object) -> None:
        if exc[0] is not None and self._proc is not None:
            self._proc.terminate()
        self.close()
