"""Issue 29's measuring tools and the executor change: the loop's part timer finds the parts it
names, the bench's docs are generated between their markers, and a forked Dask worker runs its
BLAS on one thread as the pool's spawned workers do. (Speed itself is the bench's, not a test's.)"""

from __future__ import annotations

import types

import numpy as np

from fitorobot_nav.app import bench, bench_doc


def test_part_timer_keeps_exclusive_times() -> None:
    now = [0]  # a clock the parts advance by known amounts
    pt = bench._PartTimer(clock=lambda: now[0])

    def inner() -> None:
        now[0] += 20

    timed_inner = pt.wrap("inner", inner)

    def outer() -> None:
        now[0] += 10
        timed_inner()
        now[0] += 5

    pt.wrap("outer", outer)()
    pt.wrap("outer", outer)()
    # the callee's time is its own part, not its caller's
    assert pt.ns == {"inner": 40, "outer": 30} and pt.calls == {"inner": 2, "outer": 2}


def test_loop_parts_finds_every_named_part_of_the_default_run() -> None:
    """A 3 s default run: every _INNER_PARTS method is found and called at its rate (a renamed
    attribute would silently drop a part from the table), and the parts add up to the loop."""
    from fitorobot_nav.app.launch import RunOptions

    per_s, calls, loop_s, sim = bench.loop_parts(RunOptions(duration=3.0))
    for _, _, part in bench._INNER_PARTS:
        assert calls.get(part, 0) > 0, part
    assert abs(calls["plant.terramechanics_step"] / sim - 50.0) < 1.0  # plant.dt 20 ms
    assert abs(sum(per_s.values()) - 1000.0 * loop_s / sim) < 1e-6 * 1000.0 * loop_s / sim
    assert per_s["bus_and_executor"] > 0.0


def test_bench_doc_replaces_the_block_between_its_markers() -> None:
    marks = ("<!-- x:begin -->", "<!-- x:end -->")
    text = "a\n  <!-- x:begin -->\n  old\n  <!-- x:end -->\nb\n"
    assert bench_doc._replace(text, marks, "new 1\nnew 2") == \
        "a\n  <!-- x:begin -->\n  new 1\n  new 2\n  <!-- x:end -->\nb\n"
    b = {"entries": {"cli.run.default.wall": {"median_ms": 2950.0, "p99_ms": 3010.0, "n": 3}},
         "ratios": {"run.realtime_factor": 20.14, "cli.run.default_over_its_simulation": 1.71}}
    s = bench_doc.readme_sentence(b, "load 1.2")
    assert "2.95 s (median of 3)" in s and "20.1x real time" in s and "load 1.2" in s
    block = bench_doc.results_block(b, "out/bench.json", "load 1.2")
    assert "| `cli.run.default.wall` | 2950 ms | 3010 ms | 3 |" in block and "| `run.realtime_factor` | 20.1 |" in block


def _blas_threads(t: types.SimpleNamespace) -> dict:
    import threadpoolctl

    return {"threads": [i["num_threads"] for i in threadpoolctl.threadpool_info()], "key": t.key}


def test_local_cluster_workers_run_blas_on_one_thread() -> None:
    from fitorobot_nav.app.sweep import executors

    got: list[dict] = []
    tasks = [types.SimpleNamespace(key=f"k{i}") for i in range(2)]
    st = executors.execute(_blas_threads, tasks, lambda t, r: got.append(r), jobs=2, scheduler="local")
    assert st.workers == 2 and sorted(r["key"] for r in got) == ["k0", "k1"]
    assert all(r["threads"] and set(r["threads"]) == {1} for r in got), got
    assert np.isfinite(st.startup_s)
