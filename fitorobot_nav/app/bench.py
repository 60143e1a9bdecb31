"""``fitorobot-nav bench``: per-step timings and whole-run speed, side by side in one run.

Each provider returns timing samples (ms) per entry name and derived ratios; the
results go to bench.json as {"entries": {NAME: {"median_ms", "p99_ms", "n"}},
"ratios": {NAME: value}}. A new subsystem adds one provider line to PROVIDERS.
Timings are wall-clock on a shared machine: compare ratios within one run.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import io
import itertools
import json
import math
import platform
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

Samples = dict[str, list[float]]
Ratios = dict[str, float]


def _stepper(c: Any, errs: Any, ref: Any, slip: Any) -> Callable[[], object]:
    k = itertools.count()
    return lambda: c.step(errs[next(k) % 64], ref, slip)


def time_calls(fn: Callable[[], object], n: int, warmup: int = 20,
               clock: Callable[[], int] = time.perf_counter_ns) -> list[float]:
    """Time of each of n calls, in ms: wall time, or ``clock``'s (``time.thread_time_ns``: the
    calling thread's CPU, whose p99 is the call's where the wall clock's is the scheduler's)."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(n):
        t0 = clock()
        fn()
        out.append((clock() - t0) / 1e6)
    return out


def bench_linear_controllers(quick: bool) -> tuple[Samples, Ratios]:
    from fitorobot_nav.core.control.base import ControllerContext, ReferenceState, SlipEstimate
    from fitorobot_nav.core.control.registry import make_controller
    from fitorobot_nav.core.models import RobotParams

    rng = np.random.Generator(np.random.PCG64(1))
    ctx = ControllerContext(robot=RobotParams(), ts=0.35)
    ref = ReferenceState(0.0, 0.0, 0.0, 0.0, 0.6, 0.5)
    slip = SlipEstimate(0.12, 0.1)
    errs = rng.normal(0, [0.1, 0.05, 0.05], (64, 3))
    samples: Samples = {}
    for name in ("oc", "fl"):
        samples[f"controller.{name}.step"] = time_calls(
            _stepper(make_controller(name, ctx), errs, ref, slip), 500 if quick else 5000)
    return samples, {}


def bench_run(quick: bool) -> tuple[Samples, Ratios]:
    """The default run (as `fitorobot-nav run`: circle, MPC, gravel, seed 0) with the fused
    localiser and with the book's vo-vc, in pairs of adjacent runs whose order alternates, after
    a short warm-up run (a process's first run pays one-off costs: lazy imports, caches, 0.3 s).
    ``run.realtime_factor.fused_over_vo-vc`` is the median over the pairs of the two runs'
    realtime-factor ratio (both simulate the same time): the machine's drift over the pairs
    cancels in it (issue 16: >= 0.9). ``run.circle.wall`` and ``run.realtime_factor`` are the
    configured default's (``localiser.method``, fused)."""
    from fitorobot_nav.app.launch import RunOptions, load_config, run

    methods = ("fused", "vo-vc")
    walls: dict[str, list[float]] = {m: [] for m in methods}
    sims: dict[str, float] = {}
    run(RunOptions(duration=3.0))
    for k in range(1 if quick else 4):
        for m in methods[::1 if k % 2 == 0 else -1]:
            r = run(RunOptions(localization=m))
            walls[m].append(1000.0 * r.summary["wall_time_s"])
            sims[m] = float(r.summary["sim_time_s"])
    rtf = {m: sims[m] / (float(np.median(walls[m])) / 1000.0) for m in methods}
    pairs = [(sims["fused"] / f) / (sims["vo-vc"] / v) for f, v in zip(walls["fused"], walls["vo-vc"])]
    default = load_config().localiser.method
    samples: Samples = {f"run.circle.wall.{m}": walls[m] for m in methods}
    ratios: Ratios = {f"run.realtime_factor.{m}": rtf[m] for m in methods}
    ratios["run.realtime_factor.fused_over_vo-vc"] = float(np.median(pairs))
    # the pairs' spread: on a loaded 2-core machine a single pair moves by +-15 % (docs/results.md)
    ratios["run.realtime_factor.fused_over_vo-vc.pair_min"] = float(min(pairs))
    ratios["run.realtime_factor.fused_over_vo-vc.pair_max"] = float(max(pairs))
    if default in rtf:
        samples["run.circle.wall"], ratios["run.realtime_factor"] = walls[default], rtf[default]
    return samples, ratios


def bench_cli_run(quick: bool) -> tuple[Samples, Ratios]:
    """The whole default command as a user runs it (`fitorobot-nav run --quiet`, a fresh
    process: start-up, imports, textures, simulation, summary, figures, output folder)."""
    import subprocess
    import sys
    import tempfile

    walls, outside = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(1 if quick else 3):
            t0 = time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "fitorobot_nav", "run", "--quiet", "--out", f"{tmp}/run"],
                               capture_output=True)
            if r.returncode not in (0, 3):  # 3: finished but degraded (its status says why): still timed
                raise subprocess.CalledProcessError(r.returncode, r.args, r.stdout, r.stderr)
            walls.append(1000.0 * (time.perf_counter() - t0))
            # the same process's simulation loop (summary wall_time_s): what is left is start-up,
            # imports, building the nodes, the output and the figures; their ratio does not move
            # with this shared machine's speed, which the absolute times do (by up to 1.8x)
            sim_ms = 1000.0 * json.loads(Path(f"{tmp}/run/summary.json").read_text())["wall_time_s"]
            outside.append(walls[-1] - sim_ms)
    ratios = [w / (w - o) for w, o in zip(walls, outside)]
    return ({"cli.run.default.wall": walls, "cli.run.default.outside_simulation": outside},
            {"cli.run.default_over_its_simulation": float(np.median(ratios))})


def bench_experiment_parallel(quick: bool) -> tuple[Samples, Ratios]:
    """`experiment controllers` (one seed, ground truth only; --quick: 3 s runs, oc and fl)
    with --jobs 1 and --jobs N (every core), and the speed-up."""
    import tempfile

    from fitorobot_nav.app.experiments import controllers
    from fitorobot_nav.app.experiments.parallel import default_jobs
    from fitorobot_nav.core.control.registry import controller_names

    n = default_jobs()
    kw: dict[str, Any] = {"n_seeds": 1, "quiet": True, "with_vision": False,
                          "controllers": ["oc", "fl"] if quick else list(controller_names()),
                          "duration": 3.0 if quick else None}
    walls: dict[int, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for jobs in (1, n):
            t0 = time.perf_counter()
            with contextlib.redirect_stdout(io.StringIO()):  # its table is not the bench's output
                controllers.main(out_dir=Path(tmp) / f"j{jobs}", jobs=jobs, **kw)
            walls[jobs] = 1000.0 * (time.perf_counter() - t0)
    return ({"experiment.controllers.jobs1.wall": [walls[1]], "experiment.controllers.jobsN.wall": [walls[n]]},
            {"experiment.parallel_speedup": walls[1] / walls[n], "experiment.parallel_jobs": float(n)})


def bench_sweep(quick: bool) -> tuple[Samples, Ratios]:
    """`sweep` throughput (runs per minute) of one small spec (FL and MPC on the circle, VO+VC,
    6 seeds of 20 s; --quick: one seed of 2 s) with --jobs 1, --jobs 2 and a 2-worker Dask LocalCluster, in this run.
    Throughput over the whole execution (Dask: starting the cluster included) and, for Dask,
    after the cluster is up; the runs themselves are identical on every executor."""
    import contextlib
    import io
    import tempfile

    from fitorobot_nav.app.sweep import command

    duration, seeds = (2.0, 1) if quick else (20.0, 6)
    text = (f"run: {{scenario: circle, duration: {duration}, localization: vo-vc}}\n"
            f"factors: {{controller: [fl, mpc]}}\nseeds: {{first: 0, count: {seeds}}}\n")
    rpm: dict[str, float] = {}
    samples: Samples = {}
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "bench_sweep.yaml"
        spec.write_text(text)
        for tag, kw in (("jobs1", {"jobs": 1}), ("jobs2", {"jobs": 2}), ("dask2", {"jobs": 2, "scheduler": "local"})):
            with contextlib.redirect_stdout(io.StringIO()):  # the sweep's tables are not the bench's
                command.main(str(spec), str(Path(tmp) / tag), quiet=True, plots=False, **kw)
            info = json.loads((Path(tmp) / tag / "sweep.json").read_text())
            samples[f"sweep.{tag}.wall"] = [1000.0 * info["wall_time_s"]]
            rpm[tag] = float(info["runs_per_minute"])
            rpm[f"{tag}.after_startup"] = float(info["runs_per_minute_after_startup"])
    return samples, {"sweep.jobs1.runs_per_min": rpm["jobs1"], "sweep.jobs2.runs_per_min": rpm["jobs2"],
                     "sweep.dask2.runs_per_min": rpm["dask2"],
                     "sweep.dask2.runs_per_min_after_startup": rpm["dask2.after_startup"],
                     "sweep.dask2_over_jobs2": rpm["dask2"] / rpm["jobs2"],
                     "sweep.dask2_over_jobs2.after_startup": rpm["dask2.after_startup"] / rpm["jobs2"],
                     "sweep.jobs2_over_jobs1": rpm["jobs2"] / rpm["jobs1"]}


def bench_lmi(quick: bool) -> tuple[Samples, Ratios]:
    """The LMI controller's online step and its two weight methods (closed form vs LP (4.10))."""
    from fitorobot_nav.app.launch import cache_dir
    from fitorobot_nav.core.control.base import ReferenceState, SlipEstimate
    from fitorobot_nav.core.control.lmi import (
        LmiController,
        lp_weight_data,
        weights_closed_form,
        weights_lp,
    )
    from fitorobot_nav.core.control.lmi_design import (
        LmiDesignParams,
        box_from_params,
        load_or_synthesize,
    )

    params = LmiDesignParams()
    design = load_or_synthesize(params, box_from_params(params), None, cache_dir() / "lmi")
    box = design.box
    rng = np.random.Generator(np.random.PCG64(2))
    gammas = rng.uniform(box.lo, box.hi, size=(64, 4))
    errs = rng.normal(0, [0.05, 0.03, 0.03], (64, 3))
    ctrl = LmiController(design)
    lp = lp_weight_data(box)
    k = itertools.count()
    n = 300 if quick else 3000

    def step() -> object:
        j = next(k) % 64
        g = gammas[j]
        return ctrl.step(errs[j], ReferenceState(0.0, 0.0, 0.0, 0.0, g[0], g[1]), SlipEstimate(g[2], g[3]))

    samples = {
        "controller.lmi.step": time_calls(step, n),
        "lmi.weights.closed_form": time_calls(lambda: weights_closed_form(box, gammas[next(k) % 64]), n),
        "lmi.weights.lp": time_calls(lambda: weights_lp(box, gammas[next(k) % 64], data=lp), n // 3),
    }
    ratio = float(np.median(samples["lmi.weights.lp"]) / np.median(samples["lmi.weights.closed_form"]))
    return samples, {"lmi.weights_lp_over_closed_form": ratio}


def bench_vo(quick: bool) -> tuple[Samples, Ratios]:
    """One VO+VC frame pair (both cameras, 320x240, gravel, 0.45 m/s turning gently), matched
    in the predicted windows and over the whole image."""
    from fitorobot_nav.app.launch import load_config
    from fitorobot_nav.core.sim.camera_rig import CameraRig, make_scene
    from fitorobot_nav.core.sim.plant import PlantState
    from fitorobot_nav.core.vision import VOParams, time_frame_pair

    cfg = load_config()
    vo = VOParams(method="vo-vc")
    rig = CameraRig(cfg.plant.cameras, vo.ground_camera, vo.pan_camera, make_scene("gravel", cfg.plant.cameras), cfg.robot.b)
    rng = np.random.Generator(np.random.PCG64(3))
    v, w, dt = 0.45, 0.1, 0.2
    st = [PlantState(t=k * dt, pose=np.array([v * dt * k, 0.0, w * dt * k]), track_speed=np.array([v, v]),
                     sprocket_angle=np.zeros(2), slip=np.zeros(2)) for k in (0, 1)]
    (g0, p0), (g1, p1) = (rig.measure(s, rng) for s in st)
    tm = time_frame_pair(vo, (g0, g1), (p0, p1), dt, predicted_forward_m=v * dt, predicted_dtheta=w * dt,
                         repeats=30 if quick else 300)
    samples = {"vo.frame_pair": [1000 * x for x in tm.windowed_samples_s],
               "vo.frame_pair.full_image": [1000 * x for x in tm.full_samples_s]}
    return samples, {"vo.full_over_windowed": float(np.median(samples["vo.frame_pair.full_image"])
                                                   / np.median(samples["vo.frame_pair"]))}


def _mpc_config(cfg: Any, n: int) -> Any:
    """The configured MPC at horizon n. Timing only: the configured W (the dynamic plant's,
    w_theta 2.55 deg) empties E - R_20 (Assumption 4); the step's cost is the QP's size, so
    N = 20 is timed with the kinematic plant's W of before issue 15."""
    import dataclasses

    from fitorobot_nav.core.control.tube_design import MpcParams

    cc = cfg.controller_config("mpc")
    assert isinstance(cc.params, MpcParams)
    prm = dataclasses.replace(cc.params, horizon=n)
    if n == 20:
        prm = dataclasses.replace(prm, w_max=(0.019, 0.0055, 0.76))
    return dataclasses.replace(cc, params=prm)


def _bench_mpc_online_w(design: Any, traj: Any, rng: np.random.Generator, n_steps: int, samples: Samples) -> None:
    """Issue 25: the N = 10 step with the online W (the filter's pose covariance fed each step, the
    state tightenings shifted) beside the same step with the fixed W (w_online off)."""
    import dataclasses

    from fitorobot_nav.core.control.base import SlipEstimate
    from fitorobot_nav.core.control.tube_mpc import TubeMpcController

    times = 3.0 + (0.35 * np.arange(n_steps + 40)) % (traj.duration - 3.0 - 0.35 * 12)
    refs = [traj.state(float(t)) for t in times]
    errs = rng.normal(0, [0.03, 0.02, 0.02], (len(times), 3))
    sig = np.abs(rng.normal(0.01, 0.003, (len(times), 3)))  # position / heading sigmas of the filter's size
    for name, online in (("online_w", True), ("fixed_w", False)):
        d = dataclasses.replace(design, params=dataclasses.replace(design.params, w_online=online))
        ctrl = TubeMpcController(d, traj.preview)
        k = itertools.count()

        def step(c: TubeMpcController = ctrl, k: itertools.count[int] = k) -> object:  # type: ignore[type-arg]
            j = next(k) % len(refs)
            c.set_localisation_covariance(np.diag(sig[j, :2] ** 2), float(sig[j, 2] ** 2 / 25), float(refs[j].theta))
            return c.step(errs[j], refs[j], SlipEstimate(0.1, 0.1))

        samples[f"controller.mpc.step.n10.{name}"] = time_calls(step, n_steps)
        samples[f"controller.mpc.step.n10.{name}.thread_cpu"] = time_calls(step, n_steps, 0, time.thread_time_ns)


def bench_mpc(quick: bool) -> tuple[Samples, Ratios]:
    """The tube MPC's whole online step (linearisation update from the preview, OSQP QP,
    certificate) at N = 10 and 20, against rebuilding the same QP in cvxpy every step."""
    from fitorobot_nav.app.launch import cache_dir, load_config, load_trajectory
    from fitorobot_nav.core.control import registry
    from fitorobot_nav.core.control.base import SlipEstimate
    from fitorobot_nav.core.control.tube_cvxpy import solve_rebuilt
    from fitorobot_nav.core.control.tube_mpc import TubeMpcController

    cfg = load_config()
    traj = load_trajectory("circle", cfg.robot)
    rng = np.random.Generator(np.random.PCG64(4))
    n_steps = 200 if quick else 2000
    samples: Samples = {}
    designs = {}
    fallbacks: dict[int, int] = {}
    for n in (10, 20):
        designs[n] = registry.prepare("mpc", _mpc_config(cfg, n), traj, cache_dir())
        ctrl = TubeMpcController(designs[n], traj.preview)
        # a closed loop on the linear model along the circle's cruise, errors kept small
        # (inside the cruise: after the plan's end the reference stops and e_y is uncontrollable)
        times = 3.0 + (0.35 * np.arange(n_steps + 40)) % (traj.duration - 3.0 - 0.35 * (n + 2))
        refs = [traj.state(float(t)) for t in times]
        errs = rng.normal(0, [0.03, 0.02, 0.02], (len(times), 3))
        k = itertools.count()

        def step(c: TubeMpcController = ctrl, k: itertools.count[int] = k, refs: list = refs,  # type: ignore[type-arg]
                 errs: np.ndarray = errs) -> object:
            j = next(k) % len(refs)
            return c.step(errs[j], refs[j], SlipEstimate(0.1, 0.1))

        samples[f"controller.mpc.step.n{n}"] = time_calls(step, n_steps)
        samples[f"controller.mpc.step.n{n}.thread_cpu"] = time_calls(step, n_steps, 0, time.thread_time_ns)
        fallbacks[n] = sum(v for key, v in ctrl.counters.items() if key not in ("osqp", "mismatch_outside_W"))
    _bench_mpc_online_w(designs[10], traj, rng, n_steps, samples)
    d10 = designs[10]
    v_ref = np.tile([0.6, 0.5], (10, 1))
    errs10 = rng.normal(0, [0.03, 0.02, 0.02], (64, 3))
    k2 = itertools.count()
    samples["controller.mpc.cvxpy_rebuild.n10"] = time_calls(lambda: solve_rebuilt(d10, errs10[next(k2) % 64], v_ref),
                                                             3 if quick else 60, warmup=1 if quick else 2)
    ratio = float(np.median(samples["controller.mpc.cvxpy_rebuild.n10"]) / np.median(samples["controller.mpc.step.n10"]))
    return samples, {"mpc.cvxpy_rebuild_over_osqp.n10": ratio, "mpc.fallbacks.n10": float(fallbacks[10]),
                     "mpc.fallbacks.n20": float(fallbacks[20])}


def bench_slip_filter(quick: bool) -> tuple[Samples, Ratios]:
    """One update of the signed per-track slip filter with a frame's measurements (VO speed,
    compass yaw rate, gyro and radar window means): the localiser's per-frame cost of issue 15."""
    from fitorobot_nav.core.estimation.slip_filter import SlipFilterParams, SlipSourcesParams, SlipTracker

    rng = np.random.Generator(np.random.PCG64(3))
    tr = SlipTracker(SlipFilterParams(), SlipSourcesParams(), 0.5, 0.15, timed=False)
    noise = rng.normal(0.0, 1.0, (256, 4))
    k = itertools.count()

    def step() -> object:
        j = next(k) % 256
        n = noise[j]
        for _ in range(20):
            tr.add_gyro(0.19 + 0.001 * n[0], 1e-6)
        for _ in range(10):
            tr.add_radar(0.55 * (1 + 0.03 * n[1]), 4e-4)
        return tr.close(0.2, 0.62, 0.47, tr.camera_measurements(0.557 + 0.004 * n[2], 0.19 + 0.004 * n[3]))

    return {"slip.estimator.step": time_calls(step, 500 if quick else 5000)}, {}


class _FusedDrive:
    """A frame period's inputs to the fused filter on a consistent synthetic drive (no plant, no
    simulation truth read by the filter): tracks at constant speeds with signed slips 0.08 / 0.12,
    turning at +-0.19 rad/s (the sign flips every 10 s: an S), encoders at 50 Hz, a gyro at 100 Hz,
    the radar at 50 Hz and one camera frame at 5 Hz whose VO displacement (3.8) and keyed compass
    (3.13) follow from the same motion, the camera's scale +1.65 % (the default calibration's)."""

    def __init__(self, rng: np.random.Generator, camera_offset_m: float, b: float = 0.5, rho: float = 0.15) -> None:
        self.rng, self.l, self.b, self.rho = rng, camera_offset_m, b, rho
        self.angles, self.theta, self.theta_key, self.frame = np.zeros(2), 0.0, 0.0, 0

    def period(self, t0: float) -> tuple[list[tuple[float, np.ndarray]], list[tuple[float, float]],
                                         list[tuple[float, float]], Any]:
        """(encoder readings, gyro samples, radar samples, camera measurement) of (t0, t0 + 0.2]."""
        from fitorobot_nav.core.estimation.fused import CameraMeasurement

        v, w, dt, n = 0.55, 0.19 * (1 if (self.frame // 50) % 2 == 0 else -1), 0.2, 10
        i_r, i_l = 0.08, 0.12
        tracks = np.array([(v + 0.5 * w * self.b) / (1 - i_r), (v - 0.5 * w * self.b) / (1 - i_l)])
        enc = []
        for k in range(1, n + 1):
            self.angles = self.angles + tracks * dt / n / self.rho
            enc.append((t0 + k * dt / n, self.angles + self.rng.normal(0.0, 5e-4, 2)))
        gyro = [(t0 + k * dt / 20, w + float(self.rng.normal(0.0, 1e-3))) for k in range(1, 21)]
        radar = [(t0 + k * dt / n, v * (1 + float(self.rng.normal(0.0, 0.03)))) for k in range(1, n + 1)]
        dth = w * dt
        tx, ty = v / w * math.sin(dth), v / w * (1 - math.cos(dth))  # the arc's chord in the old frame
        ax, ay = self.l - tx, -ty
        qx, qy = math.cos(dth) * ax + math.sin(dth) * ay, -math.sin(dth) * ax + math.cos(dth) * ay
        self.theta += dth
        renew = self.frame % 5 == 4
        e = self.rng.normal(0.0, [8e-4, 5e-4, 6e-4])
        cam = CameraMeasurement(forward_m=1.0165 * (self.l - qx) + e[0], lateral_m=-1.0165 * qy + e[1],
                                sigma_forward_m=8e-4, sigma_lateral_m=5e-4,
                                compass_dtheta=self.theta - self.theta_key + e[2], compass_keyed=True,
                                compass_sigma_rad=6e-4, compass_key_renewed=renew)
        if renew:
            self.theta_key = self.theta
        self.frame += 1
        return enc, gyro, radar, cam


def _fused_frames(f: Any, drive: _FusedDrive, frames: int, timed: bool) -> tuple[list[float], list[float], list[float], int]:
    """Feed ``frames`` frame periods: each encoder reading (the prediction), the gyro and radar
    samples, then the window's close with the frame's measurements. Returns the ms of each
    prediction, of each window close and of each whole period (``timed``: the calls one by one,
    else the period as one), and how many windows used all four measurements."""
    pred, win, step, full = [], [], [], 0
    for _ in range(frames):
        t0 = 0.2 * (drive.frame + 1)
        enc, gyro, radar, cam = drive.period(t0)
        tp = time.perf_counter_ns()
        for i, (t, a) in enumerate(enc):
            f.add_gyro(*gyro[2 * i], 1e-6)
            f.add_gyro(*gyro[2 * i + 1], 1e-6)
            f.add_radar(*radar[i], (0.03 * 0.55) ** 2 + 1e-4)
            if timed:
                t1 = time.perf_counter_ns()
                f.on_encoders(t, a, 5e-4)
                pred.append((time.perf_counter_ns() - t1) / 1e6)
            else:
                f.on_encoders(t, a, 5e-4)
        t1 = time.perf_counter_ns()
        up = f.close_window(enc[-1][0], cam)
        win.append((time.perf_counter_ns() - t1) / 1e6)
        step.append((time.perf_counter_ns() - tp) / 1e6)
        full += len(up.used) == 4
    return pred, win, step, full


def bench_fused(quick: bool) -> tuple[Samples, Ratios]:
    """The fused localiser's filter (core/estimation/fused.py): one encoder prediction (50 Hz), one window
    close with a frame's gyro, compass, radar and VO measurements (5 Hz), and the whole frame
    period (10 predictions, 30 gyro and radar samples, one window), measured on its own pass
    (no per-call timers inside). The frame pair's VO matching is not in it (`vo.frame_pair`:
    vo-vc and fused share it)."""
    from fitorobot_nav.app.launch import load_config
    from fitorobot_nav.core.estimation.fused import FusedFilter
    from fitorobot_nav.core.vision import VOParams

    cfg = load_config().localiser
    offset = VOParams().ground_camera.offset_m
    frames = 100 if quick else 1000
    out: dict[str, list[float]] = {}
    shares = []
    for timed in (True, False):
        f = FusedFilter(cfg.fused, cfg.slip_filter, 0.5, 0.15, offset)
        drive = _FusedDrive(np.random.Generator(np.random.PCG64(5)), offset)
        f.on_encoders(0.0, np.zeros(2))  # the drive's start: the first window holds all its steps
        _fused_frames(f, drive, 20, timed)  # warm-up: the slips and the scale settle
        pred, win, step, full = _fused_frames(f, drive, frames, timed)
        shares.append(full / frames)
        if timed:
            out["localiser.fused.predict"], out["localiser.fused.window"] = pred, win
        else:
            out["localiser.fused.step"] = step
    return out, {"localiser.fused.windows_with_all_four": float(min(shares))}


def bench_replay(quick: bool) -> tuple[Samples, Ratios]:
    """`replay --fast` of the shipped 6 s vo-vc bag (both cameras, 320x240): every message read
    and decoded, the localiser's inputs played on the simulated clock."""
    from fitorobot_nav.app.replay import ReplayOptions, replay

    bag = Path(__file__).resolve().parents[2] / "bags" / "circle_vo-vc_gravel_6s.mcap"
    walls, read, played, sims = [], [], [], []
    for _ in range(1 if quick else 3):
        r = replay(ReplayOptions(bag=bag, rate=None)).summary["replay"]
        walls.append(1000.0 * r["wall_time_s"])
        read.append(r["messages_read"])
        played.append(r["messages_played"])
        sims.append(r["sim_time_s"])
    w = float(np.median(walls)) / 1000.0
    return {"replay.fast.circle_6s.wall": walls}, {
        "replay.fast.messages_read_per_s": read[0] / w, "replay.fast.messages_played_per_s": played[0] / w,
        "replay.fast.sim_s_per_wall_s": sims[0] / w}


EFFORT = np.array([0.34, 0.26])


def bench_plant(quick: bool) -> tuple[Samples, Ratios]:
    """One physics step (the default config's plant.dt) of the dynamic track-soil plant (sand,
    turning at 0.6 m/s, warm), and of the kinematic plant for comparison."""
    from fitorobot_nav.app.launch import load_config, load_terrain
    from fitorobot_nav.core.models import RobotParams
    from fitorobot_nav.core.sim.plant import make_plant

    cfg = load_config()
    samples: Samples = {}
    for model, name in (("terramechanics", "plant.step"), ("kinematic", "plant.kinematic.step")):
        p = make_plant(model, RobotParams(), load_terrain("sand"), cfg.plant.plant, cfg.plant.vehicle,
                       np.random.Generator(np.random.PCG64(4)))
        for _ in range(300):  # reach the steady turn
            p.step(EFFORT)
        samples[name] = time_calls(functools.partial(p.step, EFFORT), 300 if quick else 3000)
    return samples, {"plant.step_over_kinematic": float(np.median(samples["plant.step"])
                                                        / np.median(samples["plant.kinematic.step"]))}


def bench_nav2(quick: bool) -> tuple[Samples, Ratios]:
    """Nav2's followers (issue 24): one cycle of RPP and of MPPI at 2000 x 56 (with its thread
    CPU time: the wall time on a loaded machine includes waiting for a core) on the book's
    circle, beside ``controller.mpc.step.n10`` (provider mpc); and the run's realtime factor
    with each (the circle, fused localisation, as `fitorobot-nav run --controller rpp|mppi`)."""
    from fitorobot_nav.app.launch import RunOptions, load_config, load_trajectory, run
    from fitorobot_nav.core.control.mppi import Mppi
    from fitorobot_nav.core.control.path_follow import path_from_poses
    from fitorobot_nav.core.control.rpp import RegulatedPurePursuit

    cfg = load_config()
    path = path_from_poses(load_trajectory("circle", cfg.robot).pose)
    pose = np.array([0.3, 0.02, 0.1])
    samples: Samples = {}
    r = RegulatedPurePursuit(cfg.robot, cfg.controller_config("rpp").params)  # type: ignore[arg-type]
    r.set_plan(path)
    samples["controller.rpp.step"] = time_calls(lambda: r.command(pose, 0.45, 0.15), 500 if quick else 5000)
    m = Mppi(cfg.robot, cfg.controller_config("mppi").params)  # type: ignore[arg-type]
    m.set_plan(path)
    n = 20 if quick else 200
    samples["controller.mppi.step"] = time_calls(lambda: m.command(pose, 0.45, 0.15), n, warmup=5)
    cpu = []
    for _ in range(n):
        c0 = time.thread_time_ns()
        m.command(pose, 0.45, 0.15)
        cpu.append((time.thread_time_ns() - c0) / 1e6)
    samples["controller.mppi.step.thread_cpu"] = cpu
    ratios: Ratios = {}
    for name in ("rpp", "mppi"):
        res = run(RunOptions(controller=name, duration=10.0 if quick else None))
        ratios[f"run.realtime_factor.{name}"] = float(res.summary["sim_time_s"]) / float(res.summary["wall_time_s"])
    return samples, ratios


class _PartTimer:
    """Exclusive wall time per part of the simulation loop: every timer and subscription
    callback of the in-process bus, and named methods inside them, wrapped; a callee's time is
    its own part, not its caller's (a stack of running parts)."""

    def __init__(self, clock: Callable[[], int] = time.perf_counter_ns) -> None:
        self.ns: dict[str, int] = {}
        self.calls: dict[str, int] = {}
        self._stack: list[list[int]] = []
        self.clock = clock

    def wrap(self, part: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        ns, calls, stack, clock = self.ns, self.calls, self._stack, self.clock
        ns.setdefault(part, 0)
        calls.setdefault(part, 0)

        def timed(*a: Any, **k: Any) -> Any:
            frame = [0]  # the callees' time
            stack.append(frame)
            t0 = clock()
            try:
                return fn(*a, **k)
            finally:
                dt = clock() - t0
                stack.pop()
                ns[part] += dt - frame[0]
                calls[part] += 1
                if stack:
                    stack[-1][0] += dt
        return timed


# the parts of the default run timed inside the loop: (node attribute paths, the first found,
# "|" between them; method; part); a path missing on another configuration is skipped
_INNER_PARTS = (
    ("plant.plant", "step", "plant.terramechanics_step"),
    ("plant.cameras", "measure", "plant.cameras_render"),
    ("plant.cameras", "advance", "plant.suspension"),
    ("plant", "_publish_imu", "plant.imu"),
    ("localiser.loc.core.vo|localiser.fused.vo", "update", "localiser.vo"),
    ("localiser.loc.core.filter|localiser.fused.filter", "on_encoders", "localiser.fused_predict"),
    ("localiser.loc.core.filter|localiser.fused.filter", "close_window", "localiser.fused_window"),
    ("controller.controller", "step", "controller.step"),
)


def _attribute(root: Any, paths: str) -> Any:
    for path in paths.split("|"):
        obj = root
        for name in path.split("."):
            obj = getattr(obj, name, None)
            if obj is None:
                break
        if obj is not None:
            return obj
    return None


def loop_parts(options: Any = None, clock: Callable[[], int] = time.perf_counter_ns,
               ) -> tuple[dict[str, float], dict[str, int], float, float]:
    """One default run (or ``options``) with every bus callback and the _INNER_PARTS timed on
    ``clock`` (wall; time.process_time_ns: this process's CPU, all its threads, what a loaded
    machine does not distort): (ms per simulated second by part, calls by part, the loop's
    time on ``clock`` [s], simulated [s]). The part "bus_and_executor" is the loop less every
    timed part: the in-process bus's queueing and delivery, the timer heap, and this
    instrumentation's own wrappers."""
    from fitorobot_nav.app.launch import RunOptions, run

    pt = _PartTimer(clock)
    nodes: dict[str, Any] = {}
    loop_ns = [0]

    def spin(spin_until: Callable[..., None]) -> Callable[..., None]:
        def timed(*a: Any, **k: Any) -> None:
            t0 = clock()
            try:
                spin_until(*a, **k)
            finally:
                loop_ns[0] += clock() - t0
        return timed

    def hook(bus: Any) -> None:
        bus.spin_until = spin(bus.spin_until)
        for _, _, timer in bus._heap:
            timer.callback = pt.wrap(f"{timer.node}.timer", timer.callback)
        for topic, subs in bus._subs.items():
            for sub in subs:
                sub.callback = pt.wrap(f"{sub.node}.on{topic.replace('/', '.')}", sub.callback)
        for path, meth, part in _INNER_PARTS:
            obj = _attribute(nodes, path)
            if obj is not None and hasattr(obj, meth):
                setattr(obj, meth, pt.wrap(part, getattr(obj, meth)))

    class _Nodes(dict):  # type: ignore[type-arg]
        """nodes_out with attribute access for _attribute."""

        def __getattr__(self, name: str) -> Any:
            return self.get(name)

    nodes = _Nodes()
    r = run(options or RunOptions(), bus_hooks=(hook,), nodes_out=nodes)
    loop, sim = loop_ns[0] / 1e9, float(r.summary["sim_time_s"])
    per_s = {k: v / 1e6 / sim for k, v in pt.ns.items() if pt.calls[k]}
    per_s["bus_and_executor"] = 1000.0 * loop / sim - sum(per_s.values())
    return per_s, {k: n for k, n in pt.calls.items() if n}, loop, sim


def _bus_message_cost(n: int) -> list[float]:
    """ms per message through the in-process bus: an Odometry published by one node and
    delivered to another's subscribe_finite callback (the NaN/inf check, a no-op callback)."""
    from fitorobot_msgs_py import Odometry
    from fitorobot_nav.nodes.common import RejectCounter, odometry_msg, subscribe_finite
    from fitorobot_nav.runtime.inproc import InProcTransport

    bus = InProcTransport(clock_rate_hz=0.0)
    pub = bus.create_node("a").create_publisher(Odometry, "/x")
    subscribe_finite(bus.create_node("b"), Odometry, "/x", lambda m: None, RejectCounter())
    msg = odometry_msg(1.0, np.zeros(3), 0.5, 0.1)

    def one() -> None:
        pub.publish(msg)
        bus._drain()

    return time_calls(one, n)


def bench_loop(quick: bool) -> tuple[Samples, Ratios]:
    """Where the default run's loop time goes (issue 29; docs/performance.md):
    ``loop.ms_per_sim_s.<part>`` from one run with every callback timed (loop_parts), the
    per-call entries of what the other providers do not time (a camera frame pair, the
    suspension and the IMU per physics step, one bus message, the evaluation node's handling
    of a physics step's messages), and ``loop.bench_parts_over_loop``: the per-call entries of
    this and the other providers times their calls per simulated second, summed, over the
    uninstrumented loop (the table adds up when it is near 1)."""
    from fitorobot_nav.app.launch import load_config

    cfg = load_config()
    n = 100 if quick else 1000
    samples: Samples = _plant_part_samples(cfg, n)
    samples["bus.inproc.message"] = _bus_message_cost(n)
    samples["evaluation.step"] = _evaluation_step_cost(cfg, n)
    return samples, _loop_ratios()


def _plant_part_samples(cfg: Any, n: int) -> Samples:
    """A camera frame pair as the plant renders it (suspension on: the perspective ground
    view), the suspension's step and the IMU of one physics step."""
    from fitorobot_nav.core.sim.camera_rig import CameraRig, make_scene
    from fitorobot_nav.core.sim.imu import Gyro
    from fitorobot_nav.core.sim.plant import PlantState
    from fitorobot_nav.core.vision import VOParams
    from fitorobot_nav.runtime.inproc import InProcTransport

    samples: Samples = {}
    vo = VOParams()
    rig = CameraRig(cfg.plant.cameras, vo.ground_camera, vo.pan_camera, make_scene("gravel", cfg.plant.cameras),
                    cfg.robot.b)
    rng = np.random.Generator(np.random.PCG64(6))
    v, w, dt = 0.45, 0.2, cfg.plant.plant.dt
    states = [PlantState(t=k * dt, pose=np.array([v * dt * k, 0.0, w * dt * k]), track_speed=np.array([v, v]),
                         sprocket_angle=np.zeros(2), slip=np.zeros(2)) for k in range(400)]
    k = itertools.count()
    samples["plant.suspension.step"] = time_calls(lambda: rig.advance(states[next(k) % 400], dt), n)
    samples["plant.cameras.frame_pair"] = time_calls(lambda: rig.measure(states[next(k) % 400], rng),
                                                     n // 10, warmup=5)
    # the IMU of one physics step: its samples and their /imu messages (plant_node._publish_imu)
    from fitorobot_nav.nodes.plant_node import PlantNode, PlantNodeParams, plant_generators

    bus = InProcTransport(clock_rate_hz=0.0)
    gens = plant_generators(0)
    pn = PlantNode(bus.create_node("plant"), PlantNodeParams(gyro=cfg.plant.gyro), cfg.robot, load_terrain_default(),
                   gens[0], gyro_rng=gens[3])
    assert isinstance(pn.gyro, Gyro)

    def imu() -> None:
        pn._publish_imu(0.2)
        bus._queue.clear()

    samples["plant.imu.step"] = time_calls(imu, n)
    return samples


def _evaluation_step_cost(cfg: Any, n: int) -> list[float]:
    """The evaluation node's share of one physics step: the four 50 Hz messages it stores."""
    from fitorobot_msgs_py import JointState, Odometry, SlipEstimate
    from fitorobot_nav.nodes.common import joint_state_msg, odometry_msg
    from fitorobot_nav.nodes.evaluation_node import EvaluationNode, EvaluationParams
    from fitorobot_nav.runtime.inproc import InProcTransport

    ebus = InProcTransport(clock_rate_hz=0.0)
    EvaluationNode(ebus.create_node("evaluation"), EvaluationParams(), cfg.robot)
    src = ebus.create_node("src")
    pubs = {t: src.create_publisher(c, t) for t, c in (("/ground_truth/odom", Odometry), ("/odom", Odometry),
                                                      ("/ground_truth/slip", SlipEstimate),
                                                      ("/joint_states", JointState))}
    tick = itertools.count(1)

    def evaluation() -> None:
        t = 0.02 * next(tick)
        pubs["/ground_truth/odom"].publish(odometry_msg(t, np.zeros(3), 0.5, 0.1, frame_id="world"))
        pubs["/odom"].publish(odometry_msg(t, np.zeros(3), 0.5, 0.1, pose_var=(1e-4, 1e-4, 1e-5)))
        pubs["/ground_truth/slip"].publish(SlipEstimate(slip_right=0.05, slip_left=-0.04, valid=True))
        pubs["/joint_states"].publish(joint_state_msg(t, np.zeros(2), np.zeros(2)))
        ebus._drain()

    return time_calls(evaluation, n)


def _loop_ratios() -> Ratios:
    """The default run: uninstrumented (its loop), then with every part timed (loop_parts)."""
    from fitorobot_nav.app.launch import RunOptions, run

    run(RunOptions(duration=3.0))
    plain = run(RunOptions())
    wall, sim = float(plain.summary["wall_time_s"]), float(plain.summary["sim_time_s"])
    per_s, calls, wall_timed, _ = loop_parts()
    ratios: Ratios = {f"loop.ms_per_sim_s.{part}": ms for part, ms in per_s.items()}
    ratios["loop.ms_per_sim_s"] = 1000.0 * wall / sim
    ratios["loop.instrumented_over_plain"] = wall_timed / wall
    # calls per simulated second, from the instrumented run
    for part, c in calls.items():
        ratios[f"loop.calls_per_sim_s.{part}"] = c / sim
    # messages delivered to subscriptions (each one went through the bus once per subscriber)
    ratios["loop.calls_per_sim_s.messages"] = sum(c for part, c in calls.items() if ".on." in part) / sim
    return ratios


def load_terrain_default() -> Any:
    from fitorobot_nav.app.launch import load_terrain

    return load_terrain("gravel")


# (entry, calls per simulated second: a loop part's rate, or a number) whose sum over the
# measured loop is loop.bench_parts_over_loop (when every entry is in the bench run)
BENCH_PARTS: tuple[tuple[str, str | float], ...] = (
    ("plant.step", "plant.timer"),
    ("plant.cameras.frame_pair", "plant.cameras_render"),
    ("plant.suspension.step", "plant.timer"),
    ("plant.imu.step", "plant.timer"),
    ("vo.frame_pair", "plant.cameras_render"),
    ("localiser.fused.step", "plant.cameras_render"),
    ("controller.mpc.step.n10", "controller.step"),
    ("bus.inproc.message", "messages"),
    ("evaluation.step", "plant.timer"),
)


# name -> "module:function(quick) -> (samples, ratios)"
PROVIDERS: Mapping[str, str] = {
    "transport": "fitorobot_nav.runtime.bench_transport:bench_transports",
    "linear": "fitorobot_nav.app.bench:bench_linear_controllers",
    "lmi": "fitorobot_nav.app.bench:bench_lmi",
    "mpc": "fitorobot_nav.app.bench:bench_mpc",
    "slip": "fitorobot_nav.app.bench:bench_slip_filter",
    "vo": "fitorobot_nav.app.bench:bench_vo",
    "fused": "fitorobot_nav.app.bench:bench_fused",
    "run": "fitorobot_nav.app.bench:bench_run",
    "cli": "fitorobot_nav.app.bench:bench_cli_run",
    "experiment": "fitorobot_nav.app.bench:bench_experiment_parallel",
    "sweep": "fitorobot_nav.app.bench:bench_sweep",
    "plant": "fitorobot_nav.app.bench:bench_plant",
    "replay": "fitorobot_nav.app.bench:bench_replay",
    "nav2": "fitorobot_nav.app.bench:bench_nav2",
    "loop": "fitorobot_nav.app.bench:bench_loop",
}


# ratios of entries from different providers: name -> (numerator, denominator), medians
CROSS_RATIOS: Mapping[str, tuple[str, str]] = {
    "localiser.fused.step_over_vo.frame_pair": ("localiser.fused.step", "vo.frame_pair"),
}


def collect(quick: bool = False, only: tuple[str, ...] = ()) -> dict:
    """Every provider's entries and ratios (``only``: those providers, by PROVIDERS name)."""
    entries: dict[str, dict[str, float]] = {}
    ratios: dict[str, float] = {}
    chosen = [n for n in PROVIDERS if not only or n in only]
    t0 = time.perf_counter()
    for k, name in enumerate(chosen):
        # progress on stderr: the whole bench takes minutes (--quick about 80 s on 2 cores)
        print(f"bench: {name} ({k + 1}/{len(chosen)}, {time.perf_counter() - t0:.0f} s so far)",
              file=sys.stderr, flush=True)
        mod, attr = PROVIDERS[name].split(":")
        samples, rat = getattr(importlib.import_module(mod), attr)(quick)
        for key, vals in samples.items():
            a = np.asarray(vals)
            entries[key] = {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "n": int(a.size)}
        ratios.update(rat)
    for key, (num, den) in CROSS_RATIOS.items():
        if num in entries and den in entries:
            ratios[key] = entries[num]["median_ms"] / entries[den]["median_ms"]
    parts: list[tuple[float, float]] = []
    for entry, part in BENCH_PARTS:
        rate = part if isinstance(part, float) else ratios.get(f"loop.calls_per_sim_s.{part}")
        if entry in entries and rate is not None:
            parts.append((entries[entry]["median_ms"], float(rate)))
    if "loop.ms_per_sim_s" in ratios and len(parts) == len(BENCH_PARTS):
        total = sum(ms * rate for ms, rate in parts)
        ratios["loop.bench_parts_ms_per_sim_s"] = total
        ratios["loop.bench_parts_over_loop"] = total / ratios["loop.ms_per_sim_s"]
    return {"entries": entries, "ratios": ratios,
            "machine": {"python": platform.python_version(), "processor": platform.machine()}}


def _ratio_text(v: float) -> str:
    """Three significant figures (a 0.93 against a 10 % target), whole numbers from 1000."""
    return f"{v:.0f}" if abs(v) >= 1000 else f"{v:.3g}"


def main(out_dir: Path, quick: bool = False, only: tuple[str, ...] = (), shown_dir: Path | None = None) -> int:
    """``shown_dir``: the folder named on the console (the final one, when ``out_dir`` is the
    output folder's temporary copy)."""
    res = collect(quick, only)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "bench.json").write_text(json.dumps(res, indent=2) + "\n")
    w = max((len(k) for k in (*res["entries"], *res["ratios"])), default=0)
    for k, e in res["entries"].items():
        print(f"  {k:<{w}}  median {e['median_ms']:10.4f} ms   p99 {e['p99_ms']:10.4f} ms   n {e['n']}")
    for k, v in res["ratios"].items():
        print(f"  {k:<{w}}  {_ratio_text(v)}")
    print(f"  wrote {(shown_dir or out_dir) / 'bench.json'}")
    return 0
