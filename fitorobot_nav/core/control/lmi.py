"""Online part of the LMI-based slip-compensation controller (Section 4.3, Fig. 4.1).

Per control period:

1. gamma = [v_r^rf, v_l^rf, i_r, i_l] from the reference and the slip estimate
   (Remark 3); a gamma outside the design box Gamma is clipped to it and flagged;
2. convex weights rho_j with A_gamma = sum_j rho_j A_gamma^j (4.10): by default the
   exact closed-form multilinear weights (A_gamma is multilinear in gamma), or the
   LP (4.10) solved with HiGHS (cross-check);
3. K(gamma) = sum_j rho_j K_j (4.9) and u = K(gamma) e (4.8).  The sign convention
   is the one of the error model (2.13)-(2.15): u_1 = v^rf - v^sl,
   u_2 = omega^rf - omega^sl and e(k+1) = A e + B_d u (2.26), so u = +K e with the
   synthesised K_j (A_j + B_d K_j is the closed loop (4.11));
4. track set-points by the constraint mapping (2.24)-(2.25) with the current
   slip estimate; saturation (|v_j| > v_max) is flagged and handled by
   :func:`saturate_tracks`.

No cvxpy here: the online step costs a few numpy operations (closed form) or one
small LP (HiGHS).

Input bound (4.44) and the weights.  The vertex LMIs (4.30) give
|[1, b/2] K_j e| <= eta (1 - i_r^j) on the ellipsoid.  With weights whose
i_r-marginal is linear (sum_j rho_j i_r^j = i_r) this gives
|[1, b/2] K(gamma) e| <= eta (1 - i_r), hence v_r <= v_r^{rf}/(1-i_r) + eta <= v^M:
the multilinear weights have this property.  A generic solution of the LP (4.10)
only reproduces A_gamma, not gamma, so :func:`weights_lp` adds the rows
sum_j rho_j gamma^j = gamma (``reproduce_gamma=True``, default) to keep (4.44).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fitorobot_nav.core.control.base import (
    ControllerContext,
    ControlOutput,
    ReferenceState,
    SlipEstimate,
    saturate_tracks,
)
from fitorobot_nav.core.control.lmi_design import (
    FORMULATION_VERSION,
    LmiDesign,
    LmiDesignParams,
    box_from_params,
    box_from_trajectory,
    load_or_synthesize,
    params_from_mapping,
    synthesize_lmi,
)
from fitorobot_nav.core.control.lp import linprog
from fitorobot_nav.core.control.registry import ControllerConfig, Preparer
from fitorobot_nav.core.models import ParameterBox, RobotParams
from fitorobot_nav.core.planning import Trajectory
from fitorobot_nav.params import to_mapping

FloatArray = NDArray[np.float64]

WEIGHT_METHODS = ("closed_form", "lp")

#: signed slips are guarded to [-SLIP_GUARD, SLIP_GUARD] in the mapping (2.24)-(2.25)
#: (division by 1 - i_j; a skid of -0.95 already means a ground speed twice the track's)
SLIP_GUARD = 0.95


# --------------------------------------------------------------------------- weights (4.10)


def weights_closed_form(box: ParameterBox, gamma: ArrayLike) -> FloatArray:
    """Exact convex weights of (4.10) by multilinear interpolation on the box.

    Same values and vertex order as :meth:`ParameterBox.multilinear_weights`
    (bit k of the index selects hi for gamma_k), written as a Kronecker product of
    the four 1-D interpolations for speed.  ``gamma`` is clipped to the box.
    """
    g = np.asarray(gamma, dtype=float)
    lo, hi = box.lo, box.hi
    t = [0.0, 0.0, 0.0, 0.0]
    for k in range(4):
        span = hi[k] - lo[k]
        if span > 0.0:
            tk = (float(g[k]) - lo[k]) / span
            t[k] = 0.0 if tk < 0.0 else (1.0 if tk > 1.0 else tk)
    # index j = b0 + 2 b1 + 4 b2 + 8 b3: the outer product over (k=3, 2, 1, 0), flattened in C order
    w3 = (1.0 - t[3], t[3])
    w2 = (1.0 - t[2], t[2])
    w1 = (1.0 - t[1], t[1])
    w0 = (1.0 - t[0], t[0])
    return np.array([a * b * c * d for a in w3 for b in w2 for c in w1 for d in w0])


@dataclass(frozen=True)
class LpWeightData:
    """Equality rows of the LP (4.10) for one box (precomputed once per design)."""

    a_eq: FloatArray
    vertices: FloatArray
    reproduce_gamma: bool


def lp_weight_data(box: ParameterBox, reproduce_gamma: bool = True) -> LpWeightData:
    """The LP (4.10) rows.  A_gamma (2.27) varies only through
    Ts (omega^rf - lambda) = Ts (v_r^rf (1-i_r) - v_l^rf (1-i_l)) / b in entries
    (0,1), (1,0) and Ts v^rf in entry (1,2): Ts and b scale both sides and drop out."""
    v = box.vertices()
    rows = [np.ones(16),
            v[:, 0] * (1 - v[:, 2]) - v[:, 1] * (1 - v[:, 3]),  # b (omega^rf - lambda)
            0.5 * (v[:, 0] + v[:, 1])]  # v^rf
    if reproduce_gamma:
        rows += [v[:, k] for k in range(4)]
    return LpWeightData(a_eq=np.array(rows), vertices=v, reproduce_gamma=reproduce_gamma)


def weights_lp(box: ParameterBox, gamma: ArrayLike, reproduce_gamma: bool = True,
               data: LpWeightData | None = None) -> FloatArray:
    """Convex weights by the LP (4.10), solved with HiGHS (``linprog(method="highs")``).

    ``gamma`` is clipped to the box.  With ``reproduce_gamma`` (default) the rows
    sum_j rho_j gamma^j = gamma are added (see the module docstring).  Raises
    RuntimeError when the LP fails.
    """
    g = np.clip(np.asarray(gamma, dtype=float), box.lo, box.hi)
    d = data if data is not None else lp_weight_data(box, reproduce_gamma)
    rhs = [1.0, g[0] * (1 - g[2]) - g[1] * (1 - g[3]), 0.5 * (g[0] + g[1])]
    if d.reproduce_gamma:
        rhs += [float(x) for x in g]
    # Duplicate vertices (degenerate box) make the rows rank-deficient; HiGHS copes.
    res = linprog(c=np.zeros(16), A_eq=d.a_eq, b_eq=np.array(rhs), bounds=(0.0, None), method="highs",
                  options={"primal_feasibility_tolerance": 1e-10})  # default 1e-7 is visible in A_gamma
    if res.status != 0 or res.x is None:
        raise RuntimeError(f"LP (4.10) failed: {res.message}")
    w = np.maximum(np.asarray(res.x, dtype=float), 0.0)
    out: FloatArray = w / w.sum()
    return out


# --------------------------------------------------------------------------- controller


class LmiController:
    """Gain-scheduled controller u = K(gamma) e (4.8)-(4.9) from a certified design (4.40)."""

    name = "lmi"

    def __init__(self, design: LmiDesign, robot: RobotParams | None = None, weights: str = "closed_form") -> None:
        if weights not in WEIGHT_METHODS:
            raise ValueError(f"weights must be one of {WEIGHT_METHODS}, got {weights!r}")
        self.design = design
        self.robot = robot or RobotParams(b=design.b, v_max=design.v_max)
        if abs(self.robot.b - design.b) > 1e-12:
            raise ValueError(f"design was synthesised for b = {design.b}, robot has b = {self.robot.b}")
        self.weights_method = weights
        self._box = design.box
        self._n = design.params.n_state
        self._gains = np.ascontiguousarray(design.gains.reshape(16, 2 * self._n))
        self._p = np.asarray(design.p)
        # parameter-dependent Lyapunov function: V = e' S(gamma)^-1 e, S(gamma) = sum_j rho_j S_j
        self._s_flat = (None if design.s_vertices is None
                        else np.ascontiguousarray(design.s_vertices.reshape(16, self._n * self._n)))
        # integral state z(k+1) = z(k) + Ts v^rf(k) e_y(k) of the augmented design (integral: lateral)
        self._z = 0.0
        self._z_max = float(design.params.e_i_max)
        self._lp = lp_weight_data(design.box) if weights == "lp" else None
        self._v_max = design.v_max
        self._b = design.b
        mid = 0.5 * (np.asarray(design.box.lo) + np.asarray(design.box.hi))
        self._default_slip = (float(mid[2]), float(mid[3]))
        self._last_slip = self._default_slip
        self.lp_failures = 0  # LP (4.10) solves that failed and fell back to the closed form

    def reset(self) -> None:
        self._last_slip = self._default_slip
        self._z = 0.0

    def _state(self, e: FloatArray, reference: ReferenceState) -> FloatArray:
        """The design's state: e, or [e; z] with the integral state, advanced here to z(k+1).

        z integrates e_y over the reference's travelled distance (the model of
        :func:`~fitorobot_nav.core.control.lmi_design.augment_integral`), so it stands still
        with the reference; |z| is clipped to E's e_i_max (the certificate's ellipsoid lies
        inside E, so the clip is inactive while the certificate holds)."""
        if self._n == 3:
            return e
        x = np.array([e[0], e[1], e[2], self._z])
        v_rf = max(0.5 * (reference.v_r + reference.v_l), 0.0)
        self._z = min(max(self._z + self.design.ts * v_rf * float(e[1]), -self._z_max), self._z_max)
        return x

    def weights(self, gamma: ArrayLike) -> FloatArray:
        if self._lp is not None:
            try:
                return weights_lp(self._box, gamma, data=self._lp)
            except RuntimeError:
                # the closed form gives the same convex combination on the box: fall back and count
                self.lp_failures += 1
        return weights_closed_form(self._box, gamma)

    def gain(self, gamma: ArrayLike) -> FloatArray:
        """K(gamma) = sum_j rho_j K_j (4.9); gamma is clipped to the box."""
        return (self.weights(gamma) @ self._gains).reshape(2, self._n)

    def step(self, error: np.ndarray, reference: ReferenceState, slip: SlipEstimate) -> ControlOutput:
        e = np.asarray(error, dtype=float)
        if slip.valid and math.isfinite(slip.i_r) and math.isfinite(slip.i_l):
            self._last_slip = (slip.i_r, slip.i_l)
        i_r, i_l = self._last_slip
        gamma = (reference.v_r, reference.v_l, i_r, i_l)
        lo, hi = self._box.lo, self._box.hi
        out_k = [gamma[k] < lo[k] - 1e-9 or gamma[k] > hi[k] + 1e-9 for k in range(4)]  # float noise is not clipping
        clipped = any(out_k)
        failures = self.lp_failures
        w = self.weights(gamma)  # both methods clip gamma to the box
        lp_failed = self.lp_failures > failures
        k_gain = (w @ self._gains).reshape(2, self._n)
        x = self._state(e, reference)
        u = k_gain @ x  # (4.8)
        # constraint mapping (2.24)-(2.25) with the current (real, signed) slip estimate; only the
        # scheduling above uses the box-clipped gamma (a clip there is counted as params_clipped)
        ir = min(max(i_r, -SLIP_GUARD), SLIP_GUARD)
        il = min(max(i_l, -SLIP_GUARD), SLIP_GUARD)
        half_b_u2 = 0.5 * self._b * float(u[1])
        v_r = (reference.v_r - float(u[0]) - half_b_u2) / (1.0 - ir)
        v_l = (reference.v_l - float(u[0]) + half_b_u2) / (1.0 - il)
        margin_r, margin_l = self._v_max - abs(v_r), self._v_max - abs(v_l)
        v_r_s, v_l_s, saturated = saturate_tracks(v_r, v_l, self._v_max)
        if self._s_flat is None:
            level = float(x @ self._p @ x)
        else:
            level = float(x @ np.linalg.solve((w @ self._s_flat).reshape(self._n, self._n), x))
        diag: dict[str, float] = {}
        diag.update({
            "lyapunov_level": level,  # e'Pe: <= 1 inside the invariant ellipsoid
            "margin_v_r": margin_r,  # v_max - |v_r| before saturation
            "margin_v_l": margin_l,
            "u1": float(u[0]),
            "u2": float(u[1]),
            "params_clipped": 1.0 if clipped else 0.0,
            # which part of gamma left the certified box Gamma (reference speeds, signed slips)
            "speed_clipped": 1.0 if (out_k[0] or out_k[1]) else 0.0,
            "slip_clipped": 1.0 if (out_k[2] or out_k[3]) else 0.0,
            "saturated": 1.0 if saturated else 0.0,
            "slip_valid": 1.0 if slip.valid else 0.0,
        })
        if self._n == 4:
            diag["integral_ey"] = float(x[3])  # z(k) of the integral action [m^2]
        flags = [name for name, on in (("lp_failed_closed_form_used", lp_failed),
                                       ("params_clipped", clipped), ("saturated", saturated),
                                       ("outside_ellipsoid", level > 1.0)) if on]
        return ControlOutput(v_r=v_r_s, v_l=v_l_s, saturated=saturated, status="+".join(flags) or "ok",
                             diagnostics=diag, detail={f"w{j}": float(w[j]) for j in range(16)})


# --------------------------------------------------------------------------- offline step (registry)


def design_inputs(config: ControllerConfig, trajectory: Trajectory | None) -> tuple[LmiDesignParams, ParameterBox]:
    """The design's parameters (v_max from the robot) and box Gamma for a run."""
    params = config.params if isinstance(config.params, LmiDesignParams) else LmiDesignParams(ts=config.ts)
    params = replace(params, v_max=config.robot.v_max)
    if params.gamma_box == "trajectory" and trajectory is not None:
        lo, hi = trajectory.track_speed_range(cruise_only=True)
        box = box_from_trajectory(np.array([lo[0], hi[0]]), np.array([lo[1], hi[1]]), params.slip_range)
    else:
        box = box_from_params(params)
    return params, box


def _inputs(config: ControllerConfig, trajectory: Trajectory | None) -> dict[str, Any]:
    params, box = design_inputs(config, trajectory)
    # the online weight method does not change the design: keep it out of the cache key
    design = {k: v for k, v in to_mapping(params).items() if k != "weights"}
    return {"formulation": FORMULATION_VERSION, "params": design,
            "box": {"lo": list(box.lo), "hi": list(box.hi)}, "b": config.robot.b}


def _build(config: ControllerConfig, trajectory: Trajectory | None) -> LmiDesign:
    params, box = design_inputs(config, trajectory)
    return synthesize_lmi(params, box, config.robot)


PREPARER: Preparer[LmiDesign] = Preparer(kind=FORMULATION_VERSION, inputs=_inputs, build=_build,
                                         dump=lambda d: d.to_json_dict(), load=LmiDesign.from_json_dict)


def make_lmi_controller(ctx: ControllerContext) -> LmiController:
    """Factory for the registry.

    ``ctx.options``: ``artefact`` or ``design`` (an :class:`LmiDesign`), or ``lmi_params``
    (LmiDesignParams or a mapping of its fields) with optional ``box``
    (ParameterBox) and ``cache_dir`` (artefact cache); ``weights``:
    "closed_form" or "lp" (default: the section's ``weights``, else "closed_form").  The design's Ts must equal ``ctx.ts``.
    """
    opts: Mapping[str, Any] = ctx.options or {}
    design = opts.get("artefact") or opts.get("design")
    if design is None:
        raw = opts.get("lmi_params")
        params = raw if isinstance(raw, LmiDesignParams) else params_from_mapping(raw or {"ts": ctx.ts,
                                                                                          "v_max": ctx.robot.v_max})
        box = opts.get("box") or box_from_params(params)
        cache = opts.get("cache_dir")
        design = load_or_synthesize(params, box, ctx.robot, Path(cache) if cache is not None else None)
    if not isinstance(design, LmiDesign):
        raise TypeError(f"options['design'] must be an LmiDesign, got {type(design).__name__}")
    if abs(design.ts - ctx.ts) > 1e-9:
        raise ValueError(f"LMI design has Ts = {design.ts} s but the controller runs at {ctx.ts} s")
    cfg = opts.get("config")
    section_weights = getattr(getattr(cfg, "params", None), "weights", "closed_form")
    return LmiController(design, ctx.robot, weights=str(opts.get("weights", section_weights)))


__all__ = [
    "LmiController",
    "LpWeightData",
    "PREPARER",
    "design_inputs",
    "SLIP_GUARD",
    "WEIGHT_METHODS",
    "lp_weight_data",
    "make_lmi_controller",
    "weights_closed_form",
    "weights_lp",
]
