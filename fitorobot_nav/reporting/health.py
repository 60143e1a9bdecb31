"""Is a finished run trustworthy? The run's status from what the evaluation received.

A run whose controller idled on stale or missing inputs (reference, estimate) for most of
its ticks, or acted on a stale slip estimate most of the time, or whose tube MPC's certificate
failed (W a bound: one step outside; W a coverage set: improbably many steps outside at its level,
issue 25), finishes without error
but is not a measurement of the stack: it is marked ``"status": "degraded"`` in
summary.json with the reasons, the CLI prints them as warnings and exits with status 3.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

#: a run is degraded when more than this fraction of controller ticks had stale inputs
DEGRADED_FRACTION = 0.5
#: ... or when the tube MPC's one-step mismatch left W in more than this fraction of its steps
#: (the certificate of Chapter 5 assumes w in W at every step; issue 15)
MISMATCH_OUTSIDE_W_FRACTION = 0.10


#: a coverage set (W at level p < 1) fails when this many steps outside are improbable at p
COVERAGE_TAIL = 1e-3


def binomial_tail(k: int, n: int, q: float) -> float:
    """P(X >= k) for X ~ Binomial(n, q) (closed form; n is a run's step count)."""
    if k <= 0:
        return 1.0
    if q <= 0.0:
        return 0.0
    return float(min(1.0, sum(math.comb(n, j) * q ** j * (1.0 - q) ** (n - j) for j in range(k, n + 1))))


def certificate_reasons(cert: Mapping[str, Any]) -> list[str]:
    """Why the tube certificate failed (issue 25). W a bound (W_coverage_level 1): one step outside
    fails it, named by its time, component and size. W a coverage set at level p: it fails only
    when the steps outside are improbable at p (binomial tail < COVERAGE_TAIL), the same rule for
    a short run as for a long one. Without a level (older summaries): the former 10 % rule."""
    checked = int(cert.get("mismatch_checked_steps", 0) or 0)
    outside = int(cert.get("mismatch_outside_W_steps", 0) or 0)
    level = cert.get("W_coverage_level")
    if not checked or not outside:
        return []
    worst = cert.get("worst_exceedance") or {}
    where = (f"; worst at t = {worst.get('t_s')} s (step {worst.get('step')}), {worst.get('component')} "
             f"{worst.get('ratio_to_W')} x W" if worst else "")
    if level is None:
        if outside > MISMATCH_OUTSIDE_W_FRACTION * checked:
            return [f"the tube MPC's one-step mismatch left W in {outside} of its {checked} steps "
                    f"({100 * outside / checked:.0f} % > {100 * MISMATCH_OUTSIDE_W_FRACTION:.0f} %): "
                    f"its certificate does not hold on this run{where}"]
        return []
    if float(level) >= 1.0:
        return [f"the tube certificate failed: W is a bound and the one-step mismatch left it in {outside} of "
                f"{checked} steps{where}"]
    tail = binomial_tail(outside, checked, 1.0 - float(level))
    if tail < COVERAGE_TAIL:
        return [f"the tube MPC's mismatch left its {100 * float(level):g} % set W in {outside} of {checked} steps: "
                f"that many is improbable at that level (binomial tail {tail:.1e} < {COVERAGE_TAIL:g}){where}"]
    return []


def run_status(inputs: Mapping[str, Any], certificate: Mapping[str, Any] | None = None) -> tuple[str, list[str]]:
    """("ok" | "degraded", reasons) from summary["inputs"] (EvaluationNode.input_health) and
    summary["certificate"] (EvaluationNode.certificate)."""
    reasons: list[str] = []
    cert = certificate or {}
    cert_reasons = certificate_reasons(cert)
    n = int(inputs.get("controller_ticks", 0))
    if n == 0:
        return "degraded", ["the controller never ran (no /controller/diagnostics received)", *cert_reasons]
    stale = inputs.get("stale_fraction", {})
    ages = inputs.get("max_age_s", {})
    if inputs.get("idle_fraction", 0.0) > DEGRADED_FRACTION:
        detail = ", ".join(f"{k} stale in {100 * stale.get(k, 0.0):.0f} % (max age {ages.get(k, 0.0):.2f} s)"
                           for k in ("reference", "estimate"))
        reasons.append(f"the controller commanded a stop for stale or missing inputs in "
                       f"{100 * inputs['idle_fraction']:.0f} % of its {n} ticks ({detail})")
    if stale.get("slip", 0.0) > DEGRADED_FRACTION:
        reasons.append(f"the slip estimate was stale in {100 * stale['slip']:.0f} % of the controller's {n} ticks "
                       f"(max age {ages.get('slip', 0.0):.2f} s)")
    reasons += cert_reasons  # after the inputs' reasons: stale inputs explain a broken certificate
    return ("degraded" if reasons else "ok"), reasons
