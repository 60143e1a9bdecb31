# The headline on issue 23's field route (docs/nav2.md): the controllers of config/sweeps/nav2.yaml
# on the `field` scenario. Its soils come from its terrain map (config/terrain_maps/field.yaml:
# pavement, gravel, a split sand strip, grass, a sand hairpin), so one terrain, the map's default
# soil gravel (--terrain gives only the ground texture and the soil off the map).
# Duration 290 s: the slowest follower, MPPI, reached the goal at 243.4 s (seed 50, not in the
# sweep), the tube MPC at 221.2 s; 290 s leaves MPPI 19 % more.
#   fitorobot-nav sweep config/sweeps/field.yaml --out out/sweeps/field
name: field
description: >-
  Book controllers (OC, FL, LMI, MPC) against Nav2's RPP and MPPI (default and tuned), fused
  localisation, dynamic plant; runs long enough for the slowest follower to reach the goal.
cells:
  - {scenario: field, duration: 290.0}
factors:
  terrain: [gravel]
  controller: [oc, fl, lmi, mpc, rpp, rpp-tuned, mppi, mppi-tuned]
seeds: {first: 0, count: 20}
figures: [path.mean_abs_cross_track_m, path.p95_abs_cross_track_m, path.mean_abs_heading_error_deg,
          path.time_to_goal_s, path.track_energy_j, path.goal_reached, path.final_position_error_m]
compare:
  factor: controller
  pairs: [[oc, rpp], [fl, rpp], [lmi, rpp], [mpc, rpp], [oc, mppi], [fl, mppi], [lmi, mppi], [mpc, mppi],
          [mpc, rpp-tuned], [mpc, mppi-tuned], [fl, rpp-tuned], [fl, mppi-tuned]]
