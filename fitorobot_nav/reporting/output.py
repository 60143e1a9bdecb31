"""Writing run outputs: summary.json, trajectory.csv, the terminal summary table, and
the output folder that only ever holds one complete run (:class:`OutputFolder`).

An output folder is ours or untouched (:func:`check_out`): ``--out`` may replace only a folder
that an earlier run of ours wrote (it holds :data:`MARKER`, written into the temporary folder
before the files and moved into place with them by one rename), an empty folder or a missing
one. Anything else (``.``, ``""``, ``/``, the home folder, a mount point, a git checkout, a
folder with other files) is refused (ConfigError, exit 2) before any work is done.
"""

from __future__ import annotations

import csv
import errno
import json
import math
import os
import shutil
import tempfile
import uuid
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from fitorobot_nav.params import ConfigError


def json_safe(value: Any) -> Any:
    """``value`` with every NaN/inf float (numpy scalars and arrays included) mapped to None
    (JSON null) and tuples/arrays to lists, so that json.dumps(..., allow_nan=False) works."""
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return [json_safe(v) for v in value.tolist()]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    return value


def write_json(path: Path, data: Mapping[str, Any]) -> Path:
    """Strict JSON: missing values (NaN, inf) are written as null, never as NaN."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(json_safe(data), indent=2, sort_keys=False, allow_nan=False) + "\n",
                    encoding="utf-8")
    return path


INCOMPLETE_SUFFIX = ".incomplete"
#: a .partial-* folder without a pid in its name (older versions) is stale after this long [s]
STALE_PARTIAL_AGE_S = 24 * 3600.0


#: the file that marks an output folder as written by fitorobot-nav (only such a folder is replaced)
MARKER = ".fitorobot-nav-output"
MARKER_TEXT = "written by fitorobot-nav: this folder is replaced as a whole by the next run with --out here\n"
#: --out needs this much free space on its file system before anything runs [bytes]; a run
#: writes about 1 MB (summary, trajectory, three figures), an experiment or sweep some MB
MIN_FREE_BYTES = 64 * 1024 * 1024


class OutputWriteError(ConfigError):
    """Writing a file of the output folder failed (a full disk, a removed folder): names the file."""


def mark_as_ours(folder: Path) -> None:
    """Write the marker, listing the folder's entries (so a file added later by someone else is seen)."""
    names = sorted(e.name for e in folder.iterdir() if e.name != MARKER)
    (folder / MARKER).write_text(MARKER_TEXT + json.dumps({"entries": names}) + "\n", encoding="utf-8")


def is_ours(folder: Path) -> bool:
    """The folder holds our marker (an earlier run of ours wrote it) and nothing the marker does
    not list (a file someone put there since makes it theirs again)."""
    m = folder / MARKER
    try:
        if not m.is_file() or m.is_symlink():
            return False
        head, _, listing = m.read_text(encoding="utf-8").partition("\n")
        if head + "\n" != MARKER_TEXT:
            return False
        listed = set(json.loads(listing)["entries"])
        return all(e.name in listed or e.name == MARKER for e in folder.iterdir())
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
        return False


def _refusal(p: Path) -> str | None:
    """Why ``p`` (absolute, normalised) may not be replaced by an output folder; None if it may."""
    if p.is_symlink():
        return "is a symbolic link (give the folder it points to, or a new folder)"
    if not p.exists():
        return None
    if not p.is_dir():
        return "exists and is not a directory"
    r = p.resolve()
    if r == Path(r.anchor) or os.path.ismount(r):
        return "is a mount point (the root of a file system) and cannot be replaced"
    for what, where in (("the working directory", Path.cwd), ("the home folder", Path.home)):
        try:
            w = where().resolve()
        except (OSError, RuntimeError):
            continue
        if r == w or r in w.parents:
            return f"is {what}" + ("" if r == w else f" or holds it ({w})")
    if (r / ".git").exists():
        return "is a git checkout"
    if is_ours(r):
        return None
    try:
        others = sorted(e.name for e in r.iterdir())
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    if others:
        shown = ", ".join(others[:3]) + (", ..." if len(others) > 3 else "")
        return (f"holds files that fitorobot-nav did not write ({shown}; no {MARKER} marker); "
                "give a new or empty folder, or move those files away")
    return None


def _free_bytes(p: Path) -> int | None:
    for d in (p, *p.parents):
        if d.exists():
            try:
                return shutil.disk_usage(d).free
            except OSError:
                return None
    return None


def check_out(target: Path | str, option: str = "--out") -> Path:
    """The absolute output folder, or ConfigError (exit 2) naming it and why it cannot be used:
    the one check of every command that writes a folder (run, launch, replay, experiment,
    sweep, bench, design). Also checks the free space; :class:`OutputFolder` checks that the
    parent can be written (a real probe: a temporary folder there)."""
    text = str(target)
    if not text.strip():
        raise ConfigError(f"{option} {text!r}: an empty path (it would be the working directory); give a folder name")
    p = Path(os.path.abspath(text))
    why = _refusal(p)
    if why is not None:
        raise ConfigError(f"{option} {text}: {why}; nothing was run")
    free = _free_bytes(p)
    if free is not None and free < MIN_FREE_BYTES:
        raise ConfigError(f"{option} {text}: only {free / 1e6:.1f} MB free on its file system "
                          f"(at least {MIN_FREE_BYTES / 1e6:.0f} MB needed); nothing was run")
    return p


def _free_name(target: Path) -> Path:
    """``target``, or the first ``TARGET.N`` that may take an output, when ``target`` became
    unusable during the work (someone put files there)."""
    if _refusal(target) is None:
        return target
    for k in range(2, 10000):
        alt = target.with_name(f"{target.name}.{k}")
        if _refusal(alt) is None:
            return alt
    raise OSError(f"no free name beside {target}")  # pragma: no cover


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_partials(target: Path) -> list[Path]:
    """Remove the temporary folders of killed runs into ``target`` (``.NAME.partial-PID-*``
    whose PID is gone; older unnamed ones after a day; ``.NAME.old-*`` left by a crash)."""
    import time

    removed = []
    for d in target.parent.glob(f".{target.name}.partial-*"):
        head = d.name[len(f".{target.name}.partial-"):].split("-", 1)[0]
        try:
            stale = not _pid_alive(int(head)) if head.isdigit() else (
                time.time() - d.stat().st_mtime > STALE_PARTIAL_AGE_S)
        except OSError:
            continue
        if stale and d.is_dir():
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
    return removed


def holds_complete_output(folder: Path) -> bool:
    """A non-empty folder whose summary.json (if any) does not say failed or interrupted."""
    if not folder.is_dir() or not any(e.name != MARKER for e in folder.iterdir()):
        return False
    summary = folder / "summary.json"
    if not summary.is_file():
        return True
    try:
        status = json.loads(summary.read_text(encoding="utf-8")).get("status", "ok")
    except (OSError, ValueError, AttributeError):
        return False
    return status not in ("failed", "interrupted", "terminated")


class OutputFolder:
    """The output folder of one run or experiment, written atomically.

    Files go into a hidden temporary folder beside ``target`` (same file system);
    :meth:`commit` moves it into place, replacing what was there. So ``target`` only ever
    holds one complete run: an interrupted or failed run leaves it as it was (the previous
    complete run, or nothing), and two concurrent runs into one ``target`` never mix
    (the last to finish wins). Creating it checks ``target`` before any work is done
    (:func:`check_out`: only a folder of ours, an empty or a missing one is replaced).
    Use as a context manager: leaving the block without :meth:`commit` discards the files,
    except after an :class:`OutputWriteError` (:meth:`writing`), which keeps what was written.
    """

    def __init__(self, target: Path | str, option: str = "--out") -> None:
        self.option = option
        self.target = check_out(target, option)
        parent = self.target.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            clean_stale_partials(self.target)
            # the pid in the name lets the next run tell a killed run's leftovers from a live one's
            self.path = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.partial-{os.getpid()}-", dir=parent))
            os.chmod(self.path, 0o777 & ~_umask())  # mkdtemp makes it 0700; the folder is the user's output
            # first (so that no temporary folder is ever without it), listed again at commit()
            (self.path / MARKER).write_text(MARKER_TEXT, encoding="utf-8")
        except OSError as exc:
            if getattr(self, "path", None) is not None:
                shutil.rmtree(self.path, ignore_errors=True)
            raise ConfigError(f"{option} {target}: cannot write there ({exc.strerror or exc})") from None
        self.committed = False
        self.kept: Path | None = None

    @contextmanager
    def writing(self, name: str) -> Iterator[Path]:
        """``with out.writing("summary.json") as path:`` an OSError while writing becomes an
        :class:`OutputWriteError` naming the file in the final folder (leaving the block then
        keeps what was written before it: see :meth:`__exit__`)."""
        try:
            yield self.path / name
        except OSError as exc:
            shown: Path | str = self.target / name
            if exc.filename:  # the file itself, named where it would have been moved to
                f = Path(os.fsdecode(exc.filename))
                shown = self.target / f.relative_to(self.path) if f.is_relative_to(self.path) else f
            raise OutputWriteError(f"{self.option} {self.target}: writing {shown} failed "
                                   f"({exc.strerror or exc})") from exc

    def written(self) -> list[str]:
        """The names written so far (the marker left out)."""
        try:
            return sorted(e.name for e in self.path.iterdir() if e.name != MARKER)
        except OSError:
            return []

    def commit(self, target: Path | None = None) -> Path:
        """Move the files into place (atomic rename); returns the final folder. The target is
        checked again (someone may have put files there during the work): if it is no longer
        ours, empty or missing, the files go beside it (``TARGET.2``, ...), never over it."""
        mark_as_ours(self.path)  # in the temporary folder: the one rename below moves it in with the files
        target = _free_name(self.target if target is None else target)
        old: list[Path] = []
        for _ in range(1000):
            try:
                os.rename(self.path, target)
                break
            except OSError as exc:
                if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                    raise
            if _refusal(target) is not None:  # filled by someone else meanwhile: never replaced
                target = _free_name(target)
                continue
            aside = target.parent / f".{target.name}.old-{uuid.uuid4().hex[:8]}"
            try:
                os.rename(target, aside)
                old.append(aside)
            except FileNotFoundError:
                pass  # another run moved it aside first: try again
        else:  # pragma: no cover - only under a pathological race
            raise OSError(f"could not move {self.path} to {target}")
        self.committed = True
        for d in old:
            shutil.rmtree(d, ignore_errors=True)
        return target

    def commit_incomplete(self) -> Path:
        """The files of a run that failed or was interrupted: into the target if it holds no
        complete output, else beside it as ``TARGET.incomplete`` (a complete earlier output
        is never replaced by a partial one)."""
        if holds_complete_output(self.target):
            return self.commit(self.target.with_name(self.target.name + INCOMPLETE_SUFFIX))
        return self.commit()

    def discard(self) -> None:
        if not self.committed:
            shutil.rmtree(self.path, ignore_errors=True)

    def __enter__(self) -> OutputFolder:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        if isinstance(ev, OutputWriteError) and not self.committed and self.written():
            # the disk filled up (or similar) while writing: what was computed and written is kept
            names = self.written()
            try:
                self.kept = self.commit_incomplete()
                ev.args = (f"{ev.args[0]}; kept what was written in {self.kept}: {', '.join(names)}",)
            except OSError:
                pass
        self.discard()


def write_trajectory_csv(path: Path, table: Mapping[str, np.ndarray]) -> Path:
    from fitorobot_nav.nodes.evaluation_node import COLUMNS, OPTIONAL_COLUMNS

    path.parent.mkdir(parents=True, exist_ok=True)
    n = len(table["t"])
    cols = (*COLUMNS, *(c for c in OPTIONAL_COLUMNS if c in table))
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for k in range(n):
            # extra pose@ columns are experiment-only; the soil columns are names
            w.writerow([v if isinstance(v := table[c][k], str) else f"{v:.6g}" for c in cols])
    return path


def certificate_rows(c: Mapping[str, Any]) -> list[tuple[str, str]]:
    """The tube certificate (one-step mismatch inside W) and the parameters outside the certified
    ranges, as summary rows (none for a controller without them)."""
    rows: list[tuple[str, str]] = []
    n = int(c.get("mismatch_checked_steps", 0) or 0)
    if n:
        inside = int(c.get("mismatch_inside_W_steps", n - int(c.get("mismatch_outside_W_steps", 0))))
        level = c.get("W_coverage_level")
        kind = ("" if level is None else " (W a bound)" if float(level) >= 1.0
                else f" (coverage figure: W is a {100 * float(level):g} % set, not a bound)")
        rows.append(("tube certificate: mismatch inside W", f"{inside} of {n} MPC steps ({100 * inside / n:.1f} %){kind}"))
        worst = c.get("worst_exceedance")
        if worst:
            rows.append(("tube certificate: worst step outside W",
                         f"t = {worst['t_s']} s (step {worst['step']}{', stopping mode' if worst.get('stop_mode') else ''}): "
                         f"{worst['component']} {worst['ratio_to_W']} x W"))
    loc = c.get("localisation_part")
    if loc:
        rows.append(("tube online W: localisation part", f"coverage {100 * loc['coverage']:.1f} % of {loc['steps']} steps "
                     f"at a stated {100 * loc['confidence']:g} % (oracle: ground truth)"))
    steps = int(c.get("controller_steps", 0) or 0)
    clipped = int(c.get("params_clipped_steps", 0) or 0)
    if steps and (clipped or c.get("range_checked_steps")):
        rows.append(("parameters outside the certified ranges",
                     f"{clipped} of {steps} steps (reference speed {c.get('speed_clipped_steps', 0)}, "
                     f"slip {c.get('slip_clipped_steps', 0)}; clipped to the design's box)"))
    return rows


def navigation_rows(nav: Mapping[str, Any]) -> list[tuple[str, str]]:
    """The navigation outcome, the path-following errors, the energy and the soils (issue 23)."""
    if not nav.get("outcome"):
        return []
    t = nav.get("outcome_time_s")
    rows = [("navigation outcome", f"{nav['outcome']} (Nav2 {nav['nav2_error_name']})"
             + (f" at t = {t:.1f} s" if t is not None else "")
             + (f", final error {nav['final_position_error_m']:.3f} m / {nav['final_heading_error_deg']:.1f} deg"
                if "final_position_error_m" in nav else ""))]
    for c in nav.get("smoothed_corners") or []:
        rows.append(("corner smoothed", f"point {c['point']} ({c['x']:.2f}, {c['y']:.2f}): {c['problem']}; "
                     f"the curve passes {c['deviation_m']:.2f} m from it"))
    ter = nav.get("terrain") or {}
    for soil, d in sorted((ter.get("per_soil") or {}).items()):
        r, lft = d.get("right_mean_abs_error_pp"), d.get("left_mean_abs_error_pp")
        rows.append((f"slip error on {soil} R / L", " / ".join("-" if v is None else f"{v:.2f}" for v in (r, lft)) + " pp"))
    tr = ter.get("transitions") or []
    if tr:
        st = [x["settling_time_s"] for x in tr]
        done = [v for v in st if v is not None]
        rows.append(("soil transitions, slip settling", f"{len(tr)}; settled {len(done)}"
                     + (f", median {sorted(done)[len(done) // 2]:.1f} s, max {max(done):.1f} s" if done else "")))
    return rows


Rows = list[tuple[str, str]]


def summary_table(s: Mapping[str, Any]) -> str:
    """The run's summary as printed by ``run``: one aligned line per figure, block by block."""
    co = s.get("compute", {})
    rows = [*_run_rows(s), *_path_rows(s.get("path") or {}), *_localisation_rows(s.get("localization", {})),
            *_vision_rows(s.get("vision") or {}, co), *navigation_rows(s.get("navigation") or {}),
            *_plant_rows(s.get("plant", {})), *_slip_rows(s.get("slip", {})),
            ("controller step median / p99", f"{co['controller_ms_median']:.3f} / {co['controller_ms_p99']:.3f} ms"),
            *_health_rows(s)]
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"  {k:<{w}}  {v}" for k, v in rows)


def _run_rows(s: Mapping[str, Any]) -> Rows:
    """The run's identity, its times and distance, and the tracking errors (2.9)."""
    tr = s.get("tracking", {})
    return [
        ("run", f"{s['scenario']} / {s['controller']} / {s['terrain']} / {s['localization_method']} / {s['transport']} / seed {s['seed']}"),
        ("sim time, wall time", f"{s['sim_time_s']:.1f} s, {s['wall_time_s']:.2f} s ({s['sim_time_s'] / max(s['wall_time_s'], 1e-9):.0f}x real time)"),
        ("distance", f"{s['distance_m']:.2f} m"),
        ("e_x mean +- std, mean |e_x|", f"{tr['mean_ex_m']:+.3f} +- {tr['std_ex_m']:.3f} m, {tr['mean_abs_ex_m']:.3f} m"),
        ("e_y mean +- std, mean |e_y|", f"{tr['mean_ey_m']:+.3f} +- {tr['std_ey_m']:.3f} m, {tr['mean_abs_ey_m']:.3f} m (max {tr['max_abs_ey_m']:.3f})"),
        ("e_th mean +- std, mean |e_th|", f"{tr['mean_eth_deg']:+.2f} +- {tr['std_eth_deg']:.2f} deg, {tr['mean_abs_eth_deg']:.2f} deg"),
    ]


def _path_rows(pa: Mapping[str, Any]) -> Rows:
    """Against the geometric path (what Nav2's followers are judged on; docs/nav2.md)."""
    if not pa:
        return []
    tg, en = pa.get("time_to_goal_s"), pa.get("track_energy_j")
    return [("path: cross-track mean / p95, heading", f"{pa['mean_abs_cross_track_m']:.3f} / "
             f"{pa['p95_abs_cross_track_m']:.3f} m, {pa['mean_abs_heading_error_deg']:.2f} deg"),
            ("path: outcome, time to goal, energy", f"{pa['outcome']}, "
             f"{'-' if tg is None else format(tg, '.1f') + ' s'}, "
             f"{'-' if en is None else format(en / 1000.0, '.1f') + ' kJ'}")]


def _localisation_rows(lo: Mapping[str, Any]) -> Rows:
    """The localisation error and its consistency against the truth (NEES)."""
    rows: Rows = []
    if 'mean_position_error_m' in lo:
        rows.append(("localisation error mean / final", f"{lo['mean_position_error_m']:.3f} m / {lo['final_position_error_m']:.3f} m ({lo['relative_error_pct']:.2f} %), heading {lo['mean_abs_heading_error_deg']:.2f} deg"))
    if lo.get("nees_samples"):
        rows.append(("NEES position / heading (vs truth)",
                     f"mean {lo['nees_position_mean']:.2f} / {lo['nees_heading_mean']:.2f}, inside 95 % bounds "
                     f"{lo['nees_position_inside_95_pct']:.1f} % / {lo['nees_heading_inside_95_pct']:.1f} %, "
                     f"inside 2 sigma {lo['position_error_within_2sigma_pct']:.1f} %"))
        if lo.get("nees_position_anees_interval_95") is not None:
            rows.append(("NEES tests, position / heading", _nees_tests(dict(lo))))
    elif "nees_samples" in lo:
        rows.append(("NEES position / heading (vs truth)", f"no covariance published ({lo['nees_skipped']} samples skipped)"))
    return rows


def _vision_rows(vi: Mapping[str, Any], co: Mapping[str, Any]) -> Rows:
    if not vi:
        return []
    rows: Rows = [("vision frames / lost / outliers", f"{vi['frames']} / {vi['lost_frames']} / {vi['outliers']}, "
                   f"{co.get('localiser_frame_ms_median', 0):.2f} ms per frame (median)")]
    rej = {k: n for k, n in (vi.get("rejected_by_reason") or {}).items() if n}
    if rej:
        rows.append(("vision matches not used, by reason", ", ".join(f"{k} {n}" for k, n in rej.items())))
    return rows


def _plant_rows(pl: Mapping[str, Any]) -> Rows:
    rows: Rows = []
    if pl:
        rows.append(("plant, lateral skid", f"{pl['model']}: mean |v_y| {pl['mean_abs_lateral_velocity_mps']:.3f} m/s, "
                     f"max sideslip {pl['max_abs_sideslip_deg']:.2f} deg"))
    if pl.get("ground_camera_outages"):
        spans = ", ".join(f"{a:g}-{b:g} s" for a, b in pl["ground_camera_outages"])
        rows.append((f"ground camera blanked ({pl.get('ground_outage_kind', '')})",
                     spans if pl.get("cameras_rendered", True) else f"{spans} (no effect: cameras not rendered)"))
    return rows


def _slip_rows(sl: Mapping[str, Any]) -> Rows:
    src = sl.get("source", "")
    label = f"slip true R / L, estimated mean ({'ORACLE: true slip + noise' if src == 'oracle' else src})"
    rows: Rows = [(label, f"{sl['true_mean_right_pct']:.2f} % / {sl['true_mean_left_pct']:.2f} %, {sl['estimated_mean_pct']:.2f} %")]
    if sl.get("mae_right_pp") is not None and sl.get("mae_left_pp") is not None:
        rows.append(("slip error R / L (vs true, after 5 s)", f"{sl['mae_right_pp']:.2f} / {sl['mae_left_pp']:.2f} pp, sign correct "
                     f"{100 * (sl.get('sign_ok_right') or 0):.0f} % / {100 * (sl.get('sign_ok_left') or 0):.0f} %; "
                     f"held {sl.get('held_messages', 0)}, invalid {sl.get('invalid_messages', 0)} of {sl.get('messages', 0)} /slip"))
    return rows


def _health_rows(s: Mapping[str, Any]) -> Rows:
    """Constraints, the certificate, faults, stale inputs and a status other than ok."""
    cn, fa = s.get("constraints", {}), s.get("faults", {})
    rows: Rows = [("state / input violations", f"{cn['state_violations']} / {cn['input_violations']}"),
                  *certificate_rows(s.get("certificate") or {}),
                  ("rejected messages / command timeouts", f"{fa['rejected_messages']} / {fa['command_timeouts']}")]
    inp = s.get("inputs") or {}
    if inp:
        st = inp.get("stale_ticks", {})
        rows.append(("stale inputs (controller ticks)",
                     f"reference {st.get('reference', 0)}, estimate {st.get('estimate', 0)}, slip {st.get('slip', 0)} "
                     f"of {inp.get('controller_ticks', 0)}; idle {100 * inp.get('idle_fraction', 0.0):.0f} %"))
    if s.get("status", "ok") != "ok":
        rows.append(("STATUS", f"{str(s['status']).upper()}: " + "; ".join(s.get("status_reasons", []))))
    return rows


def _nees_tests(lo: dict[str, Any]) -> str:
    """Bar-Shalom's tests (core.metrics.anees_test): the ANEES against its two-sided 95 % interval
    for the run's sample count, the per-sample one-sided 0.95 share, the median against chi2's."""
    def one(k: str, median_expected: float) -> str:
        a, (i0, i1) = lo[f"nees_{k}_mean"], lo[f"nees_{k}_anees_interval_95"]
        ok = "inside" if lo[f"nees_{k}_anees_inside"] else "OUTSIDE"
        return (f"ANEES {a:.2f} {ok} [{i0:.2f}, {i1:.2f}], one-sided 95 % {lo[f'nees_{k}_one_sided_95_pct']:.1f} %, "
                f"median {lo[f'nees_{k}_median']:.2f} ({median_expected})")
    return f"{one('position', 1.39)} / {one('heading', 0.45)}"
