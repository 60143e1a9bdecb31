"""Layer 3: one PI velocity loop per track, with anti-windup.

The loop drives the actuator effort u in [-1, 1] so that the measured track speed
(rho * omega_j from the encoders) follows the set-point. Two anti-windup schemes:
- back-calculation: the integrator is bled by k_t (u_sat - u_unsat);
- conditional integration (clamping): the integrator freezes while the output is
  saturated and the error would push it further into saturation.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class PIParams:
    kp: float = field(default=1.0, metadata={"range": (0.0, 100.0), "doc": "proportional gain [effort per m/s]"})
    ki: float = field(default=4.0, metadata={"range": (0.0, 1000.0), "doc": "integral gain [effort per m]"})
    anti_windup: str = field(default="back-calculation", metadata={"choices": ("back-calculation", "conditional", "none"), "doc": "anti-windup scheme"})
    kt: float = field(default=2.0, metadata={"range": (0.0, 1000.0), "doc": "back-calculation tracking gain [1/s]"})
    u_min: float = field(default=-1.0, metadata={"range": (-1.0, 0.0), "doc": "lowest effort"})
    u_max: float = field(default=1.0, metadata={"range": (0.0, 1.0), "doc": "highest effort"})
    feedforward: float = field(default=0.5, metadata={"range": (0.0, 10.0), "doc": "effort per m/s of set-point added ahead of the PI (1/v_max matches the plant)"})


@dataclass
class PIController:
    params: PIParams
    integral: float = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def step(self, setpoint: float, measured: float, dt: float) -> tuple[float, bool]:
        """One period: returns (effort, saturated)."""
        p = self.params
        err = setpoint - measured
        u_unsat = p.feedforward * setpoint + p.kp * err + p.ki * self.integral
        u = min(max(u_unsat, p.u_min), p.u_max)
        saturated = u != u_unsat
        if p.anti_windup == "back-calculation":
            bleed = (p.kt / p.ki) * (u - u_unsat) if p.ki > 0 else 0.0
            self.integral += (err + bleed) * dt
        elif p.anti_windup == "conditional":
            pushing = (u_unsat > p.u_max and err > 0) or (u_unsat < p.u_min and err < 0)
            if not pushing:
                self.integral += err * dt
        else:
            self.integral += err * dt
        return u, saturated
