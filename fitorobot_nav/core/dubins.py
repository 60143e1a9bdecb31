"""Dubins paths: the shortest forward path of bounded curvature between two poses.

Dubins (1957): the shortest path with curvature at most 1/r between two oriented points
is one of six words of arcs (L, R) and straights (S): LSL, RSR, LSR, RSL, RLR, LRL. The
closed forms are Shkel & Lumelsky's (2001, "Classification of the Dubins set"), in the
frame where the start is at the origin and the goal on the x axis, lengths in units of r.
Every candidate is integrated and kept only if it ends on the goal (a guard against a
degenerate case of the closed forms); the shortest survivor is returned. (The PyPI
``dubins`` package is a 2018 Cython build, unmaintained: hence these few lines.)
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

TWO_PI = 2.0 * math.pi


def _mod(a: float) -> float:
    return a % TWO_PI


def _words(alpha: float, beta: float, d: float) -> list[tuple[str, tuple[float, float, float]]]:
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    cab = math.cos(alpha - beta)
    out: list[tuple[str, tuple[float, float, float]]] = []
    p2 = 2 + d * d - 2 * cab + 2 * d * (sa - sb)
    if p2 >= 0:
        th = math.atan2(cb - ca, d + sa - sb)
        out.append(("LSL", (_mod(-alpha + th), math.sqrt(p2), _mod(beta - th))))
    p2 = 2 + d * d - 2 * cab + 2 * d * (sb - sa)
    if p2 >= 0:
        th = math.atan2(ca - cb, d - sa + sb)
        out.append(("RSR", (_mod(alpha - th), math.sqrt(p2), _mod(-beta + th))))
    p2 = -2 + d * d + 2 * cab + 2 * d * (sa + sb)
    if p2 >= 0:
        p = math.sqrt(p2)
        th = math.atan2(-ca - cb, d + sa + sb) - math.atan2(-2.0, p)
        out.append(("LSR", (_mod(-alpha + th), p, _mod(-_mod(beta) + th))))
    p2 = d * d - 2 + 2 * cab - 2 * d * (sa + sb)
    if p2 >= 0:
        p = math.sqrt(p2)
        th = math.atan2(ca + cb, d - sa - sb) - math.atan2(2.0, p)
        out.append(("RSL", (_mod(alpha - th), p, _mod(beta - th))))
    tmp = (6 - d * d + 2 * cab + 2 * d * (sa - sb)) / 8
    if abs(tmp) <= 1:
        p = _mod(TWO_PI - math.acos(tmp))
        t = _mod(alpha - math.atan2(ca - cb, d - sa + sb) + p / 2)
        out.append(("RLR", (t, p, _mod(alpha - beta - t + p))))
    tmp = (6 - d * d + 2 * cab + 2 * d * (sb - sa)) / 8
    if abs(tmp) <= 1:
        p = _mod(TWO_PI - math.acos(tmp))
        t = _mod(-alpha + math.atan2(-ca + cb, d + sa - sb) + p / 2)
        out.append(("LRL", (t, p, _mod(beta - alpha - t + p))))
    return out


def _advance(q: tuple[float, float, float], kind: str, length: float, r: float) -> tuple[float, float, float]:
    x, y, th = q
    if kind == "S":
        return x + length * math.cos(th), y + length * math.sin(th), th
    sgn = 1.0 if kind == "L" else -1.0
    dth = sgn * length / r
    return (x + sgn * r * (math.sin(th + dth) - math.sin(th)), y - sgn * r * (math.cos(th + dth) - math.cos(th)),
            th + dth)


def dubins_path(start: tuple[float, float, float], goal: tuple[float, float, float],
                r: float) -> list[tuple[str, float]]:
    """The shortest Dubins path as [(kind, length [m])], kind in L, S, R."""
    dx, dy = goal[0] - start[0], goal[1] - start[1]
    d = math.hypot(dx, dy) / r
    phi = math.atan2(dy, dx)
    alpha, beta = _mod(start[2] - phi), _mod(goal[2] - phi)
    best: list[tuple[str, float]] | None = None
    best_len = math.inf
    for word, seg in _words(alpha, beta, d):
        parts = [(k, float(v) * r) for k, v in zip(word, seg)]
        q = start
        for k, length in parts:
            q = _advance(q, k, length, r)
        err = math.hypot(q[0] - goal[0], q[1] - goal[1]) + abs(math.remainder(q[2] - goal[2], TWO_PI)) * r
        total = sum(length for _, length in parts)
        if err < 1e-6 * max(1.0, total) and total < best_len:
            best, best_len = parts, total
    if best is None:
        raise ValueError(f"no Dubins path from {start} to {goal} at r = {r}")
    return best


def tangent_polygon(start: tuple[float, float, float], parts: list[tuple[str, float]], r: float,
                    max_turn: float = math.pi / 3) -> NDArray[np.float64]:
    """The polyline circumscribing a Dubins path: the start, the intersection of the
    tangents at the ends of every sub-arc (arcs cut into turns of at most ``max_turn``)
    and the end. Its corners, rounded at radius r, give the Dubins path back."""
    pts = [(start[0], start[1])]
    q = start
    for kind, length in parts:
        if kind == "S" or length <= 0:
            q = _advance(q, "S" if kind == "S" else kind, length, r)
            continue
        turn = length / r
        m = max(1, math.ceil(turn / max_turn - 1e-9))
        psi = turn / m
        sgn = 1.0 if kind == "L" else -1.0
        for _ in range(m):
            t = r * math.tan(psi / 2)
            vx, vy = q[0] + t * math.cos(q[2]), q[1] + t * math.sin(q[2])
            pts.append((vx, vy))
            q = _advance(q, kind, r * psi, r)
        del sgn
    pts.append((q[0], q[1]))
    arr = np.asarray(pts, dtype=float)
    # drop duplicate consecutive points (a zero-length straight between two arcs)
    keep = np.concatenate([[True], np.hypot(*np.diff(arr, axis=0).T) > 1e-6])
    return np.asarray(arr[keep], dtype=float)
