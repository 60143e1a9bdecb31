# Issue 25's acceptance sweep: the tube MPC's certificate where the robot drives. Every shipped
# path on every terrain with the default fused localisation, 20 seeds: the one-step mismatch
# inside the bounded W (certificate.mismatch_inside_W_steps of certificate.mismatch_checked_steps),
# the steps outside the certified ranges (certificate.params_clipped_steps), state and input
# violations, the online W's localisation coverage (oracle). Large: 320 runs, the square and the
# S-shape take minutes each; docs/mpc.md says how much of it ran.
name: tube-certificate
description: >-
  The tube MPC's certificate on circle, U-shape, square and S-shape, four terrains, fused localisation.
run:
  controller: mpc
factors:
  scenario: [circle, u-shape, square, s-shape]
  terrain: [sand, gravel, grass, pavement]
seeds: {first: 0, count: 20}
# (certificate.* are in runs.csv for every run; `figures` takes the blocks below)
figures: [constraints.state_violations, constraints.input_violations, controller_diagnostics_max.violation_mismatch,
          tracking.mean_abs_ey_m]
compare: false
