# The headline (issue 24, docs/nav2.md): the book's controllers beside Nav2's Regulated Pure
# Pursuit and MPPI (defaults and one tuned configuration each) on the book's circle and U-shape,
# gravel and sand, the default fused localisation and slip source, the same seeds for every
# controller. Figures from the true pose against the geometric path (summary block `path`);
# paired comparisons of every book controller against RPP and against MPPI.
#   fitorobot-nav sweep config/sweeps/nav2.yaml --out out/sweeps/nav2
# The field route is config/sweeps/field.yaml. Durations: the slowest to the goal, MPPI on the
# circle at 45.8 s and the book's controllers on the U-shape at 102.2 s (issue 24's first
# sweep, seeds 0-2), plus 10-15 s.
name: nav2
description: >-
  Book controllers (OC, FL, LMI, MPC) against Nav2's RPP and MPPI (default and tuned), fused
  localisation, dynamic plant; runs long enough for the slowest follower to reach the goal.
cells:
  - {scenario: circle, duration: 60.0}
  - {scenario: u-shape, duration: 115.0}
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
