# `fitorobot-nav sweep config/sweeps/lmi-integral.yaml --jobs 1`: docs/lmi.md, "Integral action on the lateral error".
name: cert-lmi-integral
description: >-
  The LMI controller with integral action on e_y (issue 25) against FL, ground-truth localisation
  (oracle), the radar's slip: docs/lmi.md.
run: {localization: ground-truth, slip_source: auto}
factors:
  scenario: [circle, u-shape]
  terrain: [gravel, sand]
  controller: [lmi, fl]
seeds: {first: 0, count: 20}
figures: [tracking.mean_abs_ey_m, tracking.mean_abs_ex_m, constraints.input_violations]
compare: {factor: controller, figures: [tracking.mean_abs_ey_m]}
