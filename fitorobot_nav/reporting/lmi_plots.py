"""Figure of the LMI design (like the book's Fig. 4.2): invariant ellipsoid
{e : e'Pe <= 1}, performance region Psi (4.37), state box E (2.31) and the input
constraints (4.22) projected into the state space.

Panels: a 3-D view and three 2-D panels, one per coordinate pair, each with the
projection of the ellipsoid (solid), its section through the origin (dashed),
Psi and E (rectangles) and, in the section plane, the lines C^j K_j e = eta of
the input constraints of every vertex (faint).  e_theta is shown in degrees.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from fitorobot_nav.core.control.lmi_design import LmiDesign, problem_data
from fitorobot_nav.core.models import RobotParams

_LABELS = ("$e_x$ [m]", "$e_y$ [m]", r"$e_\theta$ [deg]")
_UNIT = np.array([1.0, 1.0, 180.0 / math.pi])  # plot units


def _ellipse(shape: np.ndarray, n: int = 200) -> np.ndarray:
    """Boundary of {z : z' shape^-1 z <= 1} (2-D), as (n, 2)."""
    lam, vec = np.linalg.eigh(shape)
    t = np.linspace(0.0, 2 * math.pi, n)
    circ = np.stack([np.cos(t), np.sin(t)])
    return (vec @ (np.sqrt(np.maximum(lam, 0.0))[:, None] * circ)).T


def plot_lmi_design(design: LmiDesign, path: Path, title: str | None = None) -> Path:
    """Write the figure to ``path`` (PNG) and return the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = problem_data(design.params, design.box, RobotParams(b=design.b, v_max=design.v_max))
    fig = plt.figure(figsize=(11, 9))
    _panel_3d(fig.add_subplot(2, 2, 1, projection="3d"), design)
    for n, (i, j) in enumerate(((0, 1), (0, 2), (1, 2))):
        _panel_2d(fig.add_subplot(2, 2, n + 2), design, data, i, j, legend=n == 0)
    fig.suptitle(title or f"LMI design (4.40): status {design.status}, mu = {design.mu:.3g}, Ts = {design.ts} s")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _panel_3d(ax3: Any, design: LmiDesign) -> None:
    """The invariant ellipsoid as a wireframe, with the edges of Psi and E."""
    e_box, psi_box = design.params.e_box, design.params.psi_box
    lam, vec = np.linalg.eigh(np.asarray(design.s)[:3, :3])  # the projection on e (without an integral state)
    uu, vv = np.meshgrid(np.linspace(0, 2 * math.pi, 40), np.linspace(0, math.pi, 20))
    sph = np.stack([np.cos(uu) * np.sin(vv), np.sin(uu) * np.sin(vv), np.cos(vv)])
    pts = np.einsum("ij,jkl->ikl", vec * np.sqrt(np.maximum(lam, 0.0)), sph) * _UNIT[:, None, None]
    ax3.plot_wireframe(pts[0], pts[1], pts[2], color="tab:blue", linewidth=0.4, alpha=0.6)
    for half, color in ((psi_box, "tab:green"), (e_box, "tab:red")):
        h = half[:3] * _UNIT
        for a in range(3):
            b_, c_ = [k for k in range(3) if k != a]
            for sb in (-1, 1):
                for sc in (-1, 1):
                    seg = np.zeros((2, 3))
                    seg[:, a] = (-h[a], h[a])
                    seg[:, b_] = sb * h[b_]
                    seg[:, c_] = sc * h[c_]
                    ax3.plot(seg[:, 0], seg[:, 1], seg[:, 2], color=color, linewidth=1.0)
    ax3.set_xlabel(_LABELS[0])
    ax3.set_ylabel(_LABELS[1])
    ax3.set_zlabel(_LABELS[2])
    ax3.set_title("invariant ellipsoid, $\\Psi$ (green), E (red)")


def _panel_2d(ax: Any, design: LmiDesign, data: Any, i: int, j: int, legend: bool) -> None:
    """Coordinates (i, j): the ellipsoid's projection and section, Psi, E and the input
    constraints (4.22) of every vertex in the section plane."""
    s, p = np.asarray(design.s), np.asarray(design.p)
    e_box, psi_box = design.params.e_box, design.params.psi_box
    idx = [i, j]
    k = 3 - i - j
    proj = _ellipse(s[np.ix_(idx, idx)]) * _UNIT[idx]
    sec = _ellipse(np.linalg.inv(p[np.ix_(idx, idx)])) * _UNIT[idx]
    ax.plot(proj[:, 0], proj[:, 1], color="tab:blue", label="ellipsoid (projection)")
    ax.plot(sec[:, 0], sec[:, 1], "--", color="tab:blue", linewidth=0.8, label=f"section {_LABELS[k]} = 0")
    for half, color, lab in ((psi_box, "tab:green", "$\\Psi$"), (e_box, "tab:red", "E")):
        hx, hy = half[i] * _UNIT[i], half[j] * _UNIT[j]
        ax.plot([-hx, hx, hx, -hx, -hx], [-hy, -hy, hy, hy, -hy], color=color, label=lab)
    lim_x, lim_y = 1.3 * e_box[i] * _UNIT[i], 1.3 * e_box[j] * _UNIT[j]
    xs = np.linspace(-lim_x, lim_x, 2) / _UNIT[i]
    first = True
    for jj in range(16):
        for c, eta in ((data.c_r[jj], data.eta_r[jj]), (data.c_l[jj], data.eta_l[jj])):
            row = c @ design.gains[jj]  # (4.22): row . e <= eta, in the section e_k = 0
            if abs(row[j]) > 1e-12:
                ys = (eta - row[i] * xs) / row[j]
                ax.plot(xs * _UNIT[i], ys * _UNIT[j], color="0.6", linewidth=0.4,
                        label="input constraints (4.22)" if first else None)
                first = False
    ax.set_xlim(-lim_x, lim_x)
    ax.set_ylim(-lim_y, lim_y)
    ax.set_xlabel(_LABELS[i])
    ax.set_ylabel(_LABELS[j])
    ax.grid(alpha=0.3)
    if legend:
        ax.legend(fontsize=7, loc="upper right")


__all__ = ["plot_lmi_design"]
