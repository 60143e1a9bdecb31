# The headline on issue 23's field route (docs/nav2.md): the cells of config/sweeps/nav2.yaml
# on the `field` scenario (its terrain map), --terrain as `run --scenario field` takes it.
# Not run in issue 24's session (the route landed at its end; docs/results.md says what ran).
#   fitorobot-nav sweep config/sweeps/field.yaml --out out/sweeps/field
name: field
description: >-
  Book controllers (OC, FL, LMI, MPC) against Nav2's RPP and MPPI (default and tuned), fused
  localisation, dynamic plant; runs long enough for the slowest follower to reach the goal.
cells:
  - {scenario: field, duration: 330.0}
factors:
  terrain: [gravel, sand]
  controller: [oc, fl, lmi, mpc, rpp, rpp-tuned, mppi, mppi-tuned]
seeds: {first: 0, count: 20}
figures: [path.mean_abs_cross_track_m, path.p95_abs_cross_track_m, path.mean_abs_heading_error_deg,
          path.time_to_goal_s, path.track_energy_j, path.goal_reached, path.final_position_error_m]
compare:
  factor: controller
  pairs: [[oc, rpp], [fl, rpp], [lmi, rpp], [mpc, rpp], [oc, mppi], [fl, mppi], [lmi, mppi], [mpc, mppi],
          [mpc, rpp-tuned], [mpc, mppi-tuned], [fl, rpp-tuned], [fl, mppi-tuned]]
