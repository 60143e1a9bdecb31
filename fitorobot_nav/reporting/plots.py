"""Run plots like the book's Figs 4.3 (trajectories), 4.6 (errors along the
travelled distance) and 4.7 (commanded vs real track speeds)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure


def _distance(table: Mapping[str, np.ndarray]) -> np.ndarray:
    d = np.hypot(np.diff(table["x_true"]), np.diff(table["y_true"]))
    return np.concatenate([[0.0], np.cumsum(d)])


# The run figures have a fixed layout (margins in inches, below): "tight" bounding boxes
# draw every figure twice and cost a third of the drawing, which a user waits for at the end
# of every run.
def _margins(fig: Figure, left: float = 0.8, right: float = 0.2, bottom: float = 0.55, top: float = 0.35,
             hspace: float = 0.12) -> None:
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h, hspace=hspace)


def plot_trajectory(table: Mapping[str, np.ndarray], path: Path, title: str) -> Path:
    """Fig. 4.3: reference, true and estimated paths."""
    fig, ax = plt.subplots(figsize=(6.6, 6))
    _margins(fig)
    if "_terrain_map" in table:  # the run's terrain map under the path (issue 23)
        draw_terrain_map(ax, str(table["_terrain_map"]), str(table["_terrains_dir"]))
    ax.plot(table["x_ref"], table["y_ref"], "k--", label="reference")
    ax.plot(table["x_true"], table["y_true"], "b-", label="robot (ground truth)")
    if np.isfinite(table["x_est"]).any():
        ax.plot(table["x_est"], table["y_est"], "g:", label="estimate (/odom)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.axis("equal")
    ax.grid(True)
    ax.legend()
    ax.set_title(f"Trajectory (cf. Fig. 4.3): {title}", fontsize="medium")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


#: fill colours of the soils on a map figure
SOIL_COLOURS = {"sand": "#e8d9a0", "gravel": "#c8c8c8", "grass": "#b8e0a0", "pavement": "#8c8c8c", "snow": "#f4f8ff"}


def draw_terrain_map(ax: Any, map_file: str, terrains_dir: str) -> None:
    """A terrain map's soils as filled regions (the default soil as the background)."""
    from matplotlib.patches import Patch, Polygon

    from fitorobot_nav.core.sim.terrain_map import load_terrain_map

    tm, _ = load_terrain_map(map_file, terrains_dir)
    ax.set_facecolor(SOIL_COLOURS.get(tm.default, "white"))
    if tm.raster is not None:
        r = tm.raster
        rgb = np.array([[int(SOIL_COLOURS.get(n, "#ffffff")[i:i + 2], 16) / 255 for i in (1, 3, 5)] for n in r.names])
        h, w = r.soils.shape
        ax.imshow(rgb[r.soils], extent=(r.origin[0], r.origin[0] + w * r.resolution_m, r.origin[1],
                                        r.origin[1] + h * r.resolution_m), zorder=0)
    for reg in tm.regions:
        ax.add_patch(Polygon(reg.polygon, closed=True, facecolor=SOIL_COLOURS.get(reg.soil, "white"),
                             edgecolor="none", zorder=0))
    handles = [Patch(facecolor=SOIL_COLOURS.get(n, "white"), label=n) for n in tm.soil_names]
    ax.add_artist(ax.legend(handles=handles, loc="lower right", fontsize="small", title="soil"))


def plot_errors(table: Mapping[str, np.ndarray], path: Path, title: str) -> Path:
    """Fig. 4.6: tracking errors along the travelled distance."""
    d = _distance(table)
    fig, axs = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    _margins(fig)
    for ax, key, lab in zip(axs, ("e_x", "e_y", "e_th"), ("e_x [m]", "e_y [m]", "e_theta [deg]")):
        y = np.degrees(table[key]) if key == "e_th" else table[key]
        ax.plot(d, y), ax.set_ylabel(lab), ax.grid(True)
    axs[-1].set_xlabel("travelled distance [m]")
    axs[0].set_title(f"Tracking errors (cf. Fig. 4.6): {title}", fontsize="medium")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_track_speeds(table: Mapping[str, np.ndarray], path: Path, title: str) -> Path:
    """Fig. 4.7: reference, commanded and measured track speeds."""
    fig, axs = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    _margins(fig)
    for ax, side, name in zip(axs, ("r", "l"), ("right", "left")):
        ax.plot(table["t"], table[f"v_{side}_ref"], "k--", label=f"v_{side}^rf")
        ax.plot(table["t"], table[f"v_{side}_cmd"], "r-", label=f"v_{side} (command)")
        ax.plot(table["t"], table[f"v_{side}_meas"], "b-", alpha=0.7, label=f"{name} encoder")
        ax.set_ylabel("[m/s]")
        ax.grid(True)
        ax.legend(loc="lower right")
    axs[-1].set_xlabel("t [s]")
    axs[0].set_title(f"Track speeds (cf. Fig. 4.7): {title}", fontsize="medium")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# file name -> drawing function, in the order "wrote ..." lists them
RUN_FIGURES: Mapping[str, Callable[[Mapping[str, np.ndarray], Path, str], Path]] = {
    "trajectory.png": plot_trajectory,
    "errors.png": plot_errors,
    "track_speeds.png": plot_track_speeds,
}


def warm_up() -> None:
    """Draw a throw-away figure like the run's (text, ticks, legend, dashed lines) into memory:
    a fresh process's first figure costs about 0.1 s more (fonts, glyph caches), which a
    figure helper pays while the run simulates rather than after it."""
    import io

    t = np.linspace(0.0, 1.0, 50)
    fig, axs = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    _margins(fig)
    for ax in axs:
        ax.plot(t, t, "k--", label="v_r^rf")
        ax.plot(t, -t, "b-", alpha=0.7, label="right encoder")
        ax.set_ylabel("e_theta [deg]")
        ax.grid(True)
        ax.legend(loc="lower right")
    axs[0].set_title("Track speeds (cf. Fig. 4.7): circle, mpc, gravel -0.5", fontsize="medium")
    axs[-1].set_xlabel("travelled distance [m]")
    fig.savefig(io.BytesIO(), dpi=110, format="png")
    plt.close(fig)


def plot_run(table: Mapping[str, np.ndarray], out_dir: Path, title: str,
             names: Sequence[str] | None = None) -> list[Path]:
    """The run's figures (all of RUN_FIGURES, or those ``names``) in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    return [RUN_FIGURES[n](table, out_dir / n, title) for n in (RUN_FIGURES if names is None else names)]


def bar_chart(labels: Sequence[str], series: Mapping[str, Sequence[float]], ylabel: str, title: str, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(labels) * max(1, len(series))), 4))
    x = np.arange(len(labels))
    w = 0.8 / max(1, len(series))
    for k, (name, vals) in enumerate(series.items()):
        ax.bar(x + k * w - 0.4 + w / 2, vals, w, label=name)
    ax.set_xticks(x, labels, rotation=30, ha="right")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, axis="y")
    ax.legend()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_paths(paths: Mapping[str, np.ndarray], title: str, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 6))
    for name, xy in paths.items():
        ax.plot(xy[:, 0], xy[:, 1], label=name)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.axis("equal")
    ax.grid(True)
    ax.legend()
    ax.set_title(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_series(x: np.ndarray, series: Mapping[str, np.ndarray], xlabel: str, ylabel: str, title: str, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, y in series.items():
        ax.plot(x, y, label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True)
    ax.legend()
    ax.set_title(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
