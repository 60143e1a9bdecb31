"""Issue 27's reproductions: nothing of the user's is ever deleted (an output folder is ours or
untouched), every way of stopping keeps the outputs, a controller that loses its estimate
stops the robot, bags and inputs are checked for what they claim."""
from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

from fitorobot_nav.app import cli
from fitorobot_nav.reporting import output
from fitorobot_nav.reporting.output import MARKER, OutputFolder

ROOT = Path(__file__).resolve().parents[1]


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    rc = cli.main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _tree(root: Path) -> dict[str, bytes]:
    """Every file under root with its content (a folder's full state)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _no_work(monkeypatch: pytest.MonkeyPatch) -> None:
    """Any simulation, replay, sweep run, bench or design started is a failure: --out is checked first."""
    import fitorobot_nav.app.bench as bench
    import fitorobot_nav.app.launch as launch
    import fitorobot_nav.app.replay as replay

    def no(*a: object, **k: object) -> None:
        raise AssertionError("work started although --out is refused")

    import fitorobot_nav.app.experiments.design_mpc as design_mpc
    import fitorobot_nav.app.sweep.command as sweep

    for mod, name in ((launch, "run"), (launch, "run_processes"), (replay, "replay"), (bench, "collect"),
                      (sweep, "_run_sweep"), (design_mpc, "run_design")):
        monkeypatch.setattr(mod, name, no)
    monkeypatch.setattr(cli, "_load", lambda target: no)  # the experiments and design lmi


# every command that takes --out (ahead of it, what the command needs to get that far)
COMMANDS = [
    ["run", "--quiet", "--duration", "3"],
    ["launch", "--transport", "inproc", "--duration", "3"],
    ["replay", "bags/square_wheel-odometry_grass_20s.mcap", "--quiet"],
    ["experiment", "ekm-vs-ckm", "--quiet"],
    ["sweep", "config/sweeps/example-2x2x20.yaml", "--quiet"],
    ["bench", "--quick"],
    ["design", "lmi"],
    ["design", "tube-mpc"],
]


@pytest.mark.parametrize("argv", COMMANDS, ids=lambda a: " ".join(a[:2]))
def test_row2_out_with_other_files_is_refused_by_every_command(argv: list[str], tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str],
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """Row 2: `--out DIR` where DIR holds other files deleted them (run, experiment, sweep,
    design lmi); replay, bench and design tube-mpc wrote into it: refused by every command."""
    _no_work(monkeypatch)
    monkeypatch.chdir(ROOT)  # the relative bag and spec paths
    d = tmp_path / "mine"
    (d / "sub").mkdir(parents=True)
    (d / "keep").write_text("x")
    (d / "sub" / "notes.txt").write_text("my notes")
    before = _tree(d)
    rc, _, err = _cli([*argv, "--out", str(d)], capsys)
    assert rc == 2, err
    assert f"--out {d}: holds files that fitorobot-nav did not write (keep, sub" in err, err
    assert _tree(d) == before and sorted(p.name for p in tmp_path.iterdir()) == ["mine"]


@pytest.mark.parametrize("out", [".", ""])
def test_row1_out_dot_or_empty_in_a_folder_and_a_checkout_is_refused(out: str, tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str],
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """Row 1: `--out .` (or "") replaced the working directory by the run's files, a checkout's
    .git included. Tried in a scratch folder with a file in it and inside a scratch git checkout:
    refused, exit 2, every file still there."""
    _no_work(monkeypatch)
    scratch = tmp_path / "p"
    scratch.mkdir()
    (scratch / "keep").write_text("x")
    repo = tmp_path / "repo"
    repo.mkdir()
    (repo / "code.py").write_text("print('mine')\n")
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-c", "init.defaultBranch=main"]
    subprocess.run([*git, "init", "-q"], cwd=repo, check=True)
    subprocess.run([*git, "add", "code.py"], cwd=repo, check=True)
    subprocess.run([*git, "commit", "-qm", "mine"], cwd=repo, check=True)
    for where in (scratch, repo):
        before = _tree(where)
        monkeypatch.chdir(where)
        for argv in (["run", "--quiet", "--duration", "3"], ["experiment", "ekm-vs-ckm", "--quiet"],
                     ["design", "lmi"]):
            rc, _, err = _cli([*argv, "--out", out], capsys)
            assert rc == 2, err
            assert ("an empty path" if out == "" else "is the working directory") in err, err
            assert _tree(where) == before
        assert (repo / ".git" / "HEAD").is_file()
    # the checkout named from outside: refused as a checkout
    monkeypatch.chdir(tmp_path)
    (scratch / "keep").unlink()  # an otherwise empty folder with only a checkout's .git is still refused
    rc, _, err = _cli(["run", "--quiet", "--out", str(repo)], capsys)
    assert rc == 2 and "is a git checkout" in err, err
    assert (repo / "code.py").read_text() == "print('mine')\n"


def test_row3_root_home_and_mount_points_are_refused_before_the_run(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str],
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """Row 3: `--out /` or a mount point ran the whole run, then failed with EBUSY: refused first."""
    _no_work(monkeypatch)
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))  # an empty home: still never replaced
    monkeypatch.chdir(tmp_path)
    mounts = [ln.split()[1] for ln in Path("/proc/mounts").read_text().splitlines()]
    mount = next(m for m in ("/proc", "/dev", "/sys", *mounts) if m != "/" and os.path.ismount(m))
    for out, why in (("/", "mount point"), (mount, "mount point"), (str(home), "is the home folder"),
                     (str(tmp_path), "is the working directory")):
        rc, _, err = _cli(["run", "--quiet", "--out", out], capsys)
        assert rc == 2 and why in err and "nothing was run" in err, (out, err)
    assert home.is_dir()


def test_out_of_ours_empty_or_missing_is_replaced_and_marked(tmp_path: Path) -> None:
    """The rule's other side: a folder an earlier run wrote (its marker), an empty one or a missing one."""
    target = tmp_path / "run"
    for _ in range(2):  # missing, then ours
        with OutputFolder(target) as out:
            (out.path / "summary.json").write_text("{}")
            out.commit()
        assert output.is_ours(target) and sorted(p.name for p in target.iterdir()) == [MARKER, "summary.json"]
    empty = tmp_path / "empty"
    empty.mkdir()
    with OutputFolder(empty) as out:
        out.commit()
    assert output.is_ours(empty)
    # someone puts a file into the folder during the work: it is not replaced, the run goes beside it
    with OutputFolder(target) as out:
        (out.path / "summary.json").write_text("new")
        (target / "user.txt").write_text("theirs")
        final = out.commit()
    assert final == tmp_path / "run.2" and (target / "user.txt").read_text() == "theirs"
    assert (final / "summary.json").read_text() == "new"


def test_row4_free_space_is_checked_first(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    _no_work(monkeypatch)

    def full(path: Any) -> Any:
        return shutil._ntuple_diskusage(10**9, 10**9 - 10**6, 10**6)  # type: ignore[attr-defined]

    monkeypatch.setattr(output.shutil, "disk_usage", full)
    rc, _, err = _cli(["run", "--quiet", "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "only 1.0 MB free" in err, err
    assert list(tmp_path.iterdir()) == []


def test_row4_a_full_disk_while_writing_names_the_file_and_keeps_the_summary(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """Row 4: ENOSPC while drawing the figures was a RuntimeError traceback and lost every result.
    Now: exit 2 naming the file, the summary printed and summary.json + trajectory.csv kept."""
    import fitorobot_nav.reporting.figure_worker as fw

    def enospc(self: Any, table: Any, out_dir: Path, title: str) -> list[Path]:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(Path(out_dir) / "errors.png"))

    monkeypatch.setattr(fw.BackgroundFigures, "draw", enospc)
    out = tmp_path / "o"
    rc, stdout, err = _cli(["run", "--quiet", "--localization", "ground-truth", "--controller", "fl",
                            "--duration", "3", "--out", str(out)], capsys)
    assert rc == 2, err
    assert "Traceback" not in err and f"writing {out / 'errors.png'} failed (No space left on device)" in err, err
    assert "e_x mean" in stdout  # the summary table came first
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "summary.json", "trajectory.csv"], err
    assert json.loads((out / "summary.json").read_text())["sim_time_s"] == pytest.approx(3.0)
    assert f"kept what was written in {out}" in err


def test_row4_a_full_disk_while_recording_keeps_the_run_and_names_the_bag(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """Row 4, --record: "[Errno 28]" naming no file, and the healthy --out discarded. Now the bag
    stops (kept as .part, named), the run finishes and its outputs are written; exit 3."""
    from fitorobot_nav.bags import mcap_format

    real = mcap_format.BagWriter.write

    def write(self: Any, *a: Any) -> None:
        if self.messages >= 200:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(self, *a)

    monkeypatch.setattr(mcap_format.BagWriter, "write", write)
    out, bag = tmp_path / "o", tmp_path / "r.mcap"
    rc, _, err = _cli(["run", "--quiet", "--localization", "ground-truth", "--controller", "fl",
                       "--duration", "3", "--out", str(out), "--record", str(bag)], capsys)
    from fitorobot_nav.exitcodes import STATUS_EXIT

    status = json.loads((out / "summary.json").read_text())["status"]  # a 3 s run may end before its goal
    assert rc == (3 if status == "ok" else STATUS_EXIT[status]), err  # an ok run with a broken bag: 3
    assert f"writing {bag}.part failed (No space left on device)" in err, err
    assert (out / "summary.json").is_file() and (out / "trajectory.png").is_file()
    rec = json.loads((out / "summary.json").read_text())["recording"]
    assert rec["messages"] == 200 and rec["path"] == f"{bag}.part" and "No space left" in rec["error"]
    assert not bag.exists() and Path(f"{bag}.part").is_file()


# ---------------------------------------------------------------- rows 5, 6, 9, 10: stopping a launch

def _trajectory(folder: Path) -> dict[str, list[float]]:
    rows = (folder / "trajectory.csv").read_text().splitlines()
    head = rows[0].split(",")
    cols: dict[str, list[float]] = {h: [] for h in head}
    for r in rows[1:]:
        for h, x in zip(head, r.split(",")):
            cols[h].append(float(x))
    return cols


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_rows5_9_10_sigterm_and_ctrl_c_brake_first_and_keep_every_output(sig: str, tmp_path: Path) -> None:
    """Row 5: SIGTERM to `launch` at 4 s wrote nothing (exit 143); row 9: Ctrl-C stopped the nodes
    with the robot at 0.58 m/s; row 10: the hang of --on-hang wait was on the console only.
    Now both keep summary.json (status terminated / interrupted), trajectory.csv and the node
    logs, the robot is braked (last speed < 0.05 m/s) before the nodes stop, and (SIGTERM run)
    a SIGSTOP/SIGCONT of the controller with --on-hang wait is in summary.json."""
    import signal
    import time

    from test_foxglove import Client
    from test_supervision import _Launch

    # half real time: a loaded machine (this one had a load of 40 on 2 cores) keeps up with it
    launch = _Launch(tmp_path, 30.0, "--rate", "0.5", *(["--on-hang", "wait"] if sig == "SIGTERM" else ["--foxglove", "0"]))
    pid = launch.pid("controller")
    client = None
    t_signal = 0.0
    if sig == "SIGINT":  # row 25: the view of launch --foxglove on the simulated clock
        url = launch.wait_for(r"live view on (ws://\S+)")[1].group(1)
        client = Client(url, ("/odom", "/cmd_vel"), {"/odom": 10**6})
        client.start()
    launch.wait_for(r"all 6 nodes up")
    try:
        if sig == "SIGTERM":
            time.sleep(1.0)
            os.kill(pid, signal.SIGSTOP)
            launch.wait_for(r"node 'controller' hung")
            time.sleep(0.5)
            os.kill(pid, signal.SIGCONT)
            time.sleep(2.0)
        else:
            # the view's readers are matched before t = 0 (the launcher waits for it: on a
            # loaded CI machine the first seconds of /odom once reached nobody)
            assert client is not None
            limit = time.monotonic() + 120.0  # a guard: the view's first /odom, on a loaded machine
            while not client.got["/odom"] and time.monotonic() < limit:
                time.sleep(0.05)
            assert client.got["/odom"], (client.diagnostics(), launch.text()[-3000:])
            time.sleep(4.0)
            t_signal = _last_stamp_s(client.got["/odom"])  # the view's latest /odom: the run's time at the signal
        launch.proc.send_signal(getattr(signal, sig))
        rc = launch.finish()
    finally:
        try:
            os.kill(pid, signal.SIGCONT)
        except ProcessLookupError:
            pass
    text = launch.text()
    assert rc == (143 if sig == "SIGTERM" else 130), text[-3000:]
    assert "Traceback" not in text and "nothing written" not in text, text[-3000:]
    s = json.loads((launch.out / "summary.json").read_text())
    assert s["status"] == ("terminated" if sig == "SIGTERM" else "interrupted"), s["status_reasons"]
    # SIGTERM: sent about 4 s of wall time (2 s of simulated time) into the run; SIGINT: when the
    # view has delivered /odom, which a loaded machine can delay (CI: 19.5 s) -- the stop is
    # within 8 s of simulated time after it either way (measured here: 2.5 s SIGINT, 1.4 s SIGTERM)
    t_sent = 4.0 if sig == "SIGTERM" else t_signal
    assert 3.0 < s["sim_time_s"] < t_sent + 8.0, (s["sim_time_s"], t_sent)
    tr = _trajectory(launch.out)
    assert s["sim_time_s"] - 1.0 < tr["t"][-1] <= s["sim_time_s"] + 0.05, (tr["t"][-1], s["sim_time_s"])  # to the end
    assert abs(tr["v_x_true"][-1]) < 0.05, tr["v_x_true"][-20:]  # braked before the nodes stopped
    assert (launch.out / "nodes" / "controller.log").is_file() and (launch.out / "nodes" / "plant.log").is_file()
    if sig == "SIGTERM":
        (hang,) = s["hangs"]
        assert hang["node"] == "controller" and hang["resumed"] and hang["longest_silence_s"] > 1.0, hang
    else:
        from rosbags.typesys import Stores, get_typestore

        assert client is not None
        client.done.set()
        client.join(10)
        # the server closes with the run: a clean close is no error
        assert client.error is None or type(client.error).__name__ == "ConnectionClosedOK", client.error
        store = get_typestore(Stores.ROS2_JAZZY)
        odom = [(t, store.deserialize_cdr(b, "nav_msgs/msg/Odometry").header.stamp) for t, b in client.got["/odom"]]
        assert len(odom) > 50, (len(odom), sorted(client.channels), {k: len(v) for k, v in client.got.items()})
        worst = max(abs(t - (st.sec * 10**9 + st.nanosec)) for t, st in odom)
        assert worst <= 1_000_000, worst  # log time within 1 ms of the header stamp (was 1.8e9 s off)
        # no stamp: the launcher's simulated clock (a loaded machine may deliver none before the stop)
        cmd = [t for t, _ in client.got["/cmd_vel"]]
        assert all(0 < t <= s["sim_time_s"] * 1e9 + 1e8 for t in cmd), (cmd[:5], sorted(client.channels))


def _last_stamp_s(odoms: list[tuple[int, bytes]]) -> float:
    """The header stamp (s) of the last Odometry a client got, decoded with rosbags' Jazzy store."""
    from rosbags.typesys import Stores, get_typestore

    st = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(odoms[-1][1], "nav_msgs/msg/Odometry").header.stamp
    return st.sec + st.nanosec * 1e-9


def test_row6_a_killed_localiser_never_speeds_the_robot_up_and_it_stops(tmp_path: Path) -> None:
    """Row 6: during the 1 s stale-input window after the localiser died the controller ramped
    /cmd_vel 0.65 -> 1.09 m/s (the robot reached 1.02 m/s before the brake). Now the command is
    held and ramped down: killed 4 s into `launch`, the true speed never exceeds its value at
    the kill and is below 0.05 m/s within 1.5 s."""
    import signal
    import time

    from test_supervision import _Launch

    launch = _Launch(tmp_path, 20.0, "--rate", "0.5")  # half real time: a loaded machine keeps up
    pid = launch.pid("localiser")
    launch.wait_for(r"all 6 nodes up")
    time.sleep(8.0)  # 4 s of simulated time
    os.kill(pid, signal.SIGKILL)
    launch.finish()
    tr = _trajectory(launch.out)
    t, v, x_est = tr["t"], tr["v_x_true"], tr["x_est"]
    # the kill: the estimate's last change (the evaluation keeps sampling the last /odom)
    k_kill = max(k for k in range(1, len(t)) if x_est[k] != x_est[k - 1])
    t_kill, v_kill = t[k_kill], v[k_kill]
    assert 3.0 < t_kill < 6.0, t_kill
    after = [(tk, vk) for tk, vk in zip(t, v) if tk > t_kill]
    # the command in flight at the kill (issued up to one period Ts = 0.35 s before it) acts
    # until the controller's next tick: the speed may still rise by that much (measured +0.015 m/s)
    rise = max(vk for _, vk in after) - v_kill
    print(f"row 6: killed at t = {t_kill:.2f} s at {v_kill:.3f} m/s; largest speed after it {v_kill + rise:.3f} m/s")
    assert rise <= 0.03, (v_kill, after[:40])
    stopped = next(tk for tk, vk in after if abs(vk) < 0.05)
    print(f"row 6: below 0.05 m/s {stopped - t_kill:.2f} s after the kill")
    assert stopped - t_kill <= 1.5, (t_kill, stopped)


def test_rows7_8_a_stopped_evaluation_keeps_the_trajectory_and_a_frozen_truth_is_no_sample(tmp_path: Path) -> None:
    """Row 7: SIGSTOP of the evaluation node: status failed but no trajectory.csv (it was killed).
    Row 8: SIGSTOP of the plant: trajectory.csv repeated the frozen truth for 2.8 s and the
    errors counted it. One launch: the evaluation stopped at 2 s, the plant at 2.3 s."""
    import signal
    import time

    from test_supervision import _Launch

    launch = _Launch(tmp_path, 20.0, "--rate", "0.5")  # half real time: a loaded machine keeps up
    pids = {n: launch.pid(n) for n in ("evaluation", "plant")}
    launch.wait_for(r"all 6 nodes up")
    try:
        time.sleep(4.0)
        os.kill(pids["evaluation"], signal.SIGSTOP)
        time.sleep(0.6)
        os.kill(pids["plant"], signal.SIGSTOP)
        rc = launch.finish()
    finally:
        for pid in pids.values():
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
    text = launch.text()
    assert rc == 1, text[-3000:]
    s = json.loads((launch.out / "summary.json").read_text())
    assert s["status"] == "failed" and any("'evaluation' hung" in r for r in s["status_reasons"]), s["status_reasons"]
    assert any("'plant' hung" in r for r in s["status_reasons"]), s["status_reasons"]
    tr = _trajectory(launch.out)  # the trajectory is there
    assert tr["t"][-1] > 1.5, tr["t"][-1]
    pose = list(zip(tr["x_true"], tr["y_true"], tr["th_true"]))
    repeated = [tr["t"][k] for k in range(1, len(pose)) if tr["t"][k] > 1.0 and pose[k] == pose[k - 1]]
    # a moving robot's truth never repeats; one row after each stop may (its truth is one sample period old)
    assert len(repeated) <= 2, repeated
    assert s["faults"]["frozen_truth_samples"] > 5, s["faults"]


# ---------------------------------------------------------------- row 11: pool workers end with their parent

def _spawn_workers(parent: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmd = (d / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == parent and b"spawn_main" in cmd:
            out.append(int(d.name))
    return out


def test_row11_pool_workers_end_with_their_parent_even_on_sigkill(tmp_path: Path) -> None:
    """Row 11: `timeout 280 fitorobot-nav bench` left its pool's workers running for 30+ min.
    The pool workers of experiment --jobs, sweep --jobs and bench (one initializer: parallel.py)
    now get SIGTERM from the kernel when their parent ends, by SIGKILL too."""
    import signal
    import sys
    import time

    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    p = subprocess.Popen([sys.executable, "-m", "fitorobot_nav", "experiment", "controllers", "--quiet", "--jobs", "2",
                          "--out", str(tmp_path / "exp")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         env=env, cwd=tmp_path, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        workers: list[int] = []
        while len(workers) < 2 and time.monotonic() < deadline:
            time.sleep(0.5)
            workers = _spawn_workers(p.pid)
        assert len(workers) == 2, workers
        time.sleep(3.0)  # the workers are running their first tasks
        p.kill()  # SIGKILL: no handler of the parent runs
        p.wait()
        deadline = time.monotonic() + 5.0  # a guard, not a speed check: the kernel's signal is immediate
        alive = list(workers)
        while alive and time.monotonic() < deadline:
            time.sleep(0.1)
            alive = [w for w in alive if Path(f"/proc/{w}").exists()
                     and (Path(f"/proc/{w}") / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"]
        assert not alive, f"workers {alive} outlived their killed parent"
    finally:
        try:
            os.killpg(p.pid, signal.SIGKILL)  # whatever is left of the test's process group
        except ProcessLookupError:
            pass


# ---------------------------------------------------------------- rows 12-16: bags checked for what they claim

SQUARE = ROOT / "bags" / "square_wheel-odometry_grass_20s.mcap"


def _copy_with_schema_text(src: Path, dst: Path, topic: str, text: bytes) -> None:
    """A copy of ``src`` (read with the mcap library) whose ``topic`` keeps its schema name but
    gets another definition text."""
    from mcap.reader import make_reader

    from fitorobot_nav.bags import BagWriter

    with open(src, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        w = BagWriter(dst, profile="ros2", metadata=meta)
        channels: dict[str, int] = {}
        for schema, ch, msg in reader.iter_messages(log_time_order=False):
            if ch.topic not in channels:
                channels[ch.topic] = w.add_channel(ch.topic, schema.name, schema.encoding,
                                                   text if ch.topic == topic else schema.data, "cdr",
                                                   {"offered_qos_profiles": ""})
            w.write(channels[ch.topic], msg.log_time, msg.publish_time, msg.data)
    w.close()


def test_row12_a_schema_text_rewritten_under_its_name_is_not_replayed(tmp_path: Path,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """Row 12: a bag whose JointState schema text was rewritten (name kept) replayed "complete,
    identical", exit 0: only the name was checked. Now the definitions are compared (rosbags'
    parser: field names and types), so /joint_states is not replayed and the replay exits 3;
    a comment added to the text changes nothing."""
    import fitorobot_msgs_py as fm
    from fitorobot_nav.bags import ros2

    _, _, text = ros2.schema_of(fm.JointState)
    edited = text.replace(b"float64[] velocity", b"float32[] velocity")
    assert edited != text
    bad, ok = tmp_path / "edited.mcap", tmp_path / "commented.mcap"
    _copy_with_schema_text(SQUARE, bad, "/joint_states", edited)
    _copy_with_schema_text(SQUARE, ok, "/joint_states", b"# a comment another tool wrote\n" + text)
    rc, _, err = _cli(["replay", str(bad), "--fast", "--quiet", "--out", str(tmp_path / "r1")], capsys)
    assert rc == 3, err
    assert "on /joint_states could not be decoded" in err and "differs from this version's definition" in err, err
    rc, _, err = _cli(["replay", str(ok), "--fast", "--quiet", "--out", str(tmp_path / "r2")], capsys)
    assert rc == 0, err


def test_row13_trailing_junk_after_a_bag_is_damage(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Row 13: 8 KB of junk appended to a bag: "complete", exit 0."""
    bag = tmp_path / "junk.mcap"
    shutil.copyfile(SQUARE, bag)
    with open(bag, "ab") as f:
        f.write(os.urandom(8192))
    rc, out, err = _cli(["replay", str(bag), "--fast", "--quiet", "--out", str(tmp_path / "r")], capsys)
    assert rc == 3, err
    assert "8192 bytes of trailing data after the end of the MCAP file" in err, err
    assert "damaged" in out and "complete," not in out


@pytest.mark.parametrize("content", [b"", b"hello, this is text\n" * 20])
def test_rows14_15_not_an_mcap_file_and_a_directory_say_so(content: bytes, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    """Row 14: a text or empty file named .mcap spoke of a missing metadata record; row 15:
    `replay DIR` said "does not exist"."""
    bag = tmp_path / "fake.mcap"
    bag.write_bytes(content)
    rc, _, err = _cli(["replay", str(bag), "--quiet", "--out", str(tmp_path / "r")], capsys)
    assert rc == 2 and "not an MCAP file" in err and "metadata" not in err, err
    d = tmp_path / "rosbag2_dir"
    d.mkdir()
    shutil.copyfile(SQUARE, d / "run_0.mcap")
    rc, _, err = _cli(["replay", str(d), "--quiet", "--out", str(tmp_path / "r")], capsys)
    assert rc == 2 and "is a directory, not an MCAP file" in err and str(d / "run_0.mcap") in err, err
    assert not (tmp_path / "r").exists()


def test_row16_a_replay_without_the_topics_its_method_needs_exits_3(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """Row 16: `replay` of the wheel-odometry bag with --localization vo-vc (no camera topics)
    printed a localisation error and exited 0; `missing_topics` only inside summary.json."""
    rc, _, err = _cli(["replay", str(SQUARE), "--localization", "vo-vc", "--fast", "--quiet",
                       "--out", str(tmp_path / "r")], capsys)
    assert rc == 3, err
    assert "the bag has no messages on /groundcam/image_raw, /pancam/image_raw" in err, err
    assert "its result is not a replay of vo-vc" in err


# ---------------------------------------------------------------- rows 17-23: sweeps, overlays, options

def test_row17_an_unknown_sweep_figure_is_refused_up_front(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """Row 17: `figures: [tracking.nope]` ran every run, wrote an empty table and exited 0."""
    _no_work(monkeypatch)
    spec = tmp_path / "s.yaml"
    spec.write_text("run: {duration: 3, localization: ground-truth}\nfactors: {controller: [fl]}\n"
                    "seeds: [0]\nfigures: [tracking.nope]\n")
    rc, _, err = _cli(["sweep", str(spec), "--quiet", "--out", str(tmp_path / "o")], capsys)
    assert rc == 2, err
    assert "figures[0] = 'tracking.nope'" in err and "has no figure 'nope'" in err and "mean_abs_ey_m" in err, err


def test_row17_the_figure_list_covers_the_summaries_of_real_runs() -> None:
    """The list the spec is checked against holds every figure of fused, vo-vc and ground-truth runs."""
    from fitorobot_nav.app.launch import RunOptions, run
    from fitorobot_nav.app.sweep.spec import FIGURE_KEYS, _check_figure, _Err
    from fitorobot_nav.app.sweep.task import flatten

    seen: set[str] = set()
    for loc in ("fused", "vo-vc", "ground-truth"):
        seen |= set(flatten(run(RunOptions(localization=loc, duration=2.0, controller="fl")).summary))
    for name in sorted(seen):
        _check_figure(_Err("test"), "figures[0]", name)  # raises for a figure the list lacks
    blocks = {n.split(".")[0] for n in seen}
    assert set(FIGURE_KEYS) <= blocks | {"certificate"}, set(FIGURE_KEYS) - blocks


def test_row18_runs_csv_says_why_a_run_is_degraded(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Row 18: a sweep of degraded runs: runs.csv said not why. An MPC run started 0.5 m and
    30 deg off the path: its one-step mismatch leaves W, degraded by the tube certificate."""
    import csv

    spec = tmp_path / "s.yaml"
    spec.write_text("run: {duration: 4, localization: ground-truth, controller: mpc, initial_error: [0.5, 0.5, 30]}\n"
                    "seeds: [0]\n")
    rc, _, err = _cli(["sweep", str(spec), "--quiet", "--jobs", "1", "--out", str(tmp_path / "o")], capsys)
    assert rc == 0, err
    (row,) = list(csv.DictReader(open(tmp_path / "o" / "runs.csv", encoding="utf-8")))
    # degraded (or, the goal not reached in 4 s, timed_out: the mismatch is among its reasons)
    assert row["status"] in ("degraded", "timed_out") and "mismatch left" in row["reason"], row


def test_row19_a_key_given_twice_in_an_overlay_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """Row 19: `ros__parameters:` twice under one node: the last silently won."""
    _no_work(monkeypatch)
    cfg = tmp_path / "dup.yaml"
    cfg.write_text("controller:\n  ros__parameters:\n    period_s: 0.3\n  ros__parameters:\n    input_timeout_s: 2.0\n")
    rc, _, err = _cli(["run", "--quiet", "--config", str(cfg), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2, err
    assert f"config file {cfg}" in err and "found duplicate key 'ros__parameters' (first at line 2)" in err, err
    assert 'line 4' in err


def test_rows20_21_options_that_cannot_apply_and_experiment_options_exit_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """Row 20: an outage after the end of the run and `--rate` in-process were silently ignored;
    row 21: `experiment ekm-vs-ckm --frames 3` exited 1."""
    _no_work(monkeypatch)
    for argv, words in ((["run", "--ground-camera-outage", "100:200", "--duration", "5"], "starts after the run ends"),
                        (["run", "--rate", "0"], "--rate 0"),
                        (["run", "--rate", "2"], "applies to --transport dds|rclpy only"),
                        (["experiment", "ekm-vs-ckm", "--frames", "3"], "unrecognized arguments: --frames 3")):
        rc, _, err = _cli([*argv, "--quiet", "--out", str(tmp_path / "o")], capsys)
        assert rc == 2 and words in err and len(err.strip().splitlines()) == 1, (argv, err)
    assert not (tmp_path / "o").exists()


def test_row22_a_sigterm_before_the_figure_helper_is_ready_prints_no_traceback(
        capfd: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """Row 22: a bad --config ended the run while the figure helper was still starting; about 1
    start in 14 the helper got the SIGTERM with the parent's handler (cli's Terminated) still
    installed and printed a traceback. Here the helper's start is slowed down (as under load)
    so that the SIGTERM always lands in that window."""
    import signal
    import time

    import fitorobot_nav.reporting.figure_worker as fw

    real = fw._serve

    def slow(*a: Any) -> None:
        time.sleep(1.0)  # the parent's handlers are still this process's
        real(*a)

    monkeypatch.setattr(fw, "_serve", slow)
    previous = signal.signal(signal.SIGTERM, cli._on_sigterm)
    try:
        figures = fw.BackgroundFigures()
        time.sleep(0.2)
        figures.__exit__(ValueError, ValueError("bad config"), None)  # terminate(): SIGTERM to the helper
    finally:
        signal.signal(signal.SIGTERM, previous)
    err = capfd.readouterr().err
    assert "Traceback" not in err and "Terminated" not in err, err


def test_row22_a_deeply_nested_config_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    _no_work(monkeypatch)
    cfg = tmp_path / "deep.yaml"
    cfg.write_text("[" * 5000)
    rc, _, err = _cli(["run", "--quiet", "--config", str(cfg), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "Traceback" not in err and str(cfg) in err, err


def test_row23_an_unwritable_home_hints_at_fitorobot_nav_cache(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """Row 23: HOME unwritable: exit 2 `[Errno 30] .../.cache` with no hint of FITOROBOT_NAV_CACHE."""
    (tmp_path / "afile").write_text("x")
    monkeypatch.delenv("FITOROBOT_NAV_CACHE", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "afile" / "home"))  # below a file: nothing can be made there
    monkeypatch.setenv("MPLCONFIGDIR", str(tmp_path / "mpl"))
    rc, _, err = _cli(["run", "--quiet", "--duration", "2", "--localization", "ground-truth",
                       "--out", str(tmp_path / "o")], capsys)
    assert rc == 2, err
    assert "set FITOROBOT_NAV_CACHE to a writable folder" in err and str(tmp_path / "afile" / "home" / ".cache") in err


# ---------------------------------------------------------------- rows 24-26: ROS 2 details

def test_row24_a_foxglove_client_joining_10_s_into_a_run_gets_tf_static() -> None:
    """Row 24: /tf_static is published once, at the start; the view dropped messages while nobody
    subscribed, so a client connecting later never got the sensor frames (3D panel)."""
    import threading

    from rosbags.typesys import Stores, get_typestore
    from test_foxglove import Client

    from fitorobot_nav.app.launch import RunOptions, run
    from fitorobot_nav.reporting.foxglove_view import FoxgloveView

    view = FoxgloveView(port=0)
    client = Client(view.url, ("/tf_static",), {"/tf_static": 2})  # two publishers: the plant, the localiser
    joined = threading.Event()

    def late_joiner(bus: Any) -> None:
        node = bus.create_node("late_joiner")

        def at_10_s() -> None:  # the run waits here (in process: one thread) for the late client
            if not joined.is_set():
                joined.set()
                client.start()
                client.done.wait(30)

        node.create_timer(10.0, at_10_s)

    try:
        run(RunOptions(duration=11.0, localization="ground-truth", controller="fl"),
            bus_hooks=[view.attach, late_joiner])
    finally:
        view.close()
    assert joined.is_set() and client.error is None, client.error
    store = get_typestore(Stores.ROS2_JAZZY)
    frames = {t.child_frame_id for _, data in client.got["/tf_static"]
              for t in store.deserialize_cdr(data, "tf2_msgs/msg/TFMessage").transforms}
    assert {"groundcam", "pancam", "odom"} <= frames, frames
    assert all(log_time < 1e9 for log_time, _ in client.got["/tf_static"])  # stamped at the start, sent at 10 s


# ---------------------------------------------------------------- row 27: help and docs

def _sub_help(name: str) -> str:
    import argparse

    p = cli.build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return " ".join(sub.choices[name].format_help().split())


def test_row27_help_texts_and_the_readme_synopsis() -> None:
    import re

    from fitorobot_nav.app.launch import SCENARIOS

    launch = _sub_help("launch")
    for opt in ("--transport", "--out", "--seed"):  # each with a help text and its default
        m = re.search(rf"{opt} \S+ (.*?)\(default: ", launch)
        assert m and len(m.group(1)) > 10, (opt, launch)
    run = _sub_help("run")
    assert "(default: ...) (default: )" not in run and "--profile book) (default" not in run, run
    top = " ".join(cli.build_parser().format_help().split())
    assert "143" in top and "keeps its summary" in top, top
    for name in ("run", "launch", "sweep", "design"):
        text = _sub_help(name)
        assert "143" in text, name
        assert "refused with exit 2" in text, name  # --out's warning
    readme = (ROOT / "README.md").read_text()
    synopsis = readme[readme.index("## Command line"):readme.index("`fitorobot-nav COMMAND --help`")]
    for cmd in ("run", "replay", "launch"):
        line = synopsis[synopsis.index(f"fitorobot-nav {cmd} "):].split("fitorobot-nav ", 2)[1]
        assert "--foxglove" in line, cmd
    assert all(s in synopsis for s in SCENARIOS), [s for s in SCENARIOS if s not in synopsis]
    assert "foxglove.websocket.v1" in _sub_help("run")  # the refused subprotocol is named


def test_row27_design_lmi_says_cached_and_bench_shows_progress(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    import fitorobot_nav.reporting.lmi_plots as lmi_plots
    from fitorobot_nav.app import bench

    def no_figure(design: Any, path: Path) -> Path:  # the figure is not what is tested
        path.write_bytes(b"")
        return path

    monkeypatch.setattr(lmi_plots, "plot_lmi_design", no_figure)
    monkeypatch.setenv("FITOROBOT_NAV_CACHE", str(tmp_path / "cache"))
    cfg = tmp_path / "common.yaml"  # the common-S design: feasible and solved in about 3 s
    cfg.write_text("lmi_controller:\n  ros__parameters:\n    lyapunov: common\n    slip_range: [0.0, 0.25]\n")
    shown = []
    for k in range(2):
        rc, out, err = _cli(["design", "lmi", "--config", str(cfg), "--out", str(tmp_path / f"d{k}")], capsys)
        assert rc == 0, err
        assert "solving (4.40)" in err
        shown.append(json.loads(out[:out.rindex("}") + 1]))
    assert shown[0]["cached"] is False and shown[1]["cached"] is True, shown
    assert shown[1]["solve_time_s"] == shown[0]["solve_time_s"]  # the original solve's, and said to be cached
    bench.collect(quick=True, only=("linear",))
    assert "bench: linear (1/1, 0 s so far)" in capsys.readouterr().err
