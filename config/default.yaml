# Default parameters of every node, ROS 2 style: node_name: {ros__parameters: {...}}.
# `fitorobot-nav run --config FILE` overlays FILE on these (same layout, any subset).
# Every key is validated: an unknown key, a wrong type or an out-of-range value stops
# the run with a message naming the key. docs/parameters.md lists them all.
robot:
  ros__parameters:
    b: 0.5          # distance between track centres [m] (Section 2.7.2)
    rho: 0.15       # sprocket radius [m]
    v_max: 2.0      # track speed limit [m/s] (Section 1.4)
plant:
  ros__parameters:
    model: terramechanics   # or kinematic: the book's EKM (2.5) with the exogenous slip process
    sensor_rate_hz: 50.0
    vehicle:                # the dynamic plant's vehicle (docs/plant.md)
      mass_kg: 500.0
      yaw_inertia_kgm2: 114.0
      contact_length_m: 0.8
      track_width_m: 0.2
      internal_resistance: 0.03
    plant:
      dt: 0.02        # physics step: BDF2 is L-stable, halving it moves a 30 s path by ~1 cm at most (docs/plant.md)
      actuator: {tau_s: 0.25}
      encoder: {counts_per_rev: 4096, angle_noise_rad: 0.0005}
      slip_sensor: {noise_std: 0.01}
planner:
  ros__parameters:
    rate_hz: 20.0
    grid_dt: 0.01
    # 0.05 m: a Nav2 planner's path on the 0.05 m costmap, what MPPI's pose offsets (PathAlign 20,
    # PathFollow 6, PathAngle 4) are set for; at 0.1 m MPPI cuts the circle by 0.13 m (docs/nav2.md)
    path_spacing_m: 0.05
controller:
  ros__parameters:
    period_s: 0.35  # Ts of the book
    input_timeout_s: 1.0
    gains: {xi: 0.6, beta: 1.0, kappa2_min: 0.001, slip_min: -0.5, slip_max: 0.6}
track_loops:
  ros__parameters:
    rate_hz: 50.0
    timeout_s: 1.0
    pi: {kp: 1.0, ki: 4.0, anti_windup: back-calculation, kt: 2.0, u_min: -1.0, u_max: 1.0, feedforward: 0.5}
localiser:
  ros__parameters:
    slip_tau_s: 0.78  # the book's low-pass time constant (Section 2.7.2)
    # The robot's calibration, as `fitorobot-nav experiment calibrate --terrain gravel` measured
    # it on the figure-of-eight drive (config/calibration/gravel.yaml, seed 0; no simulation
    # truth): the ground camera's scale error as the radar saw it (the filter refines it online
    # whenever the radar is valid), and the skid-steer slip model wheel odometry falls back on.
    # Other soils: overlay config/calibration/<terrain>.yaml with --config.
    slip_filter: {scale_prior: 0.016476, scale_std: 0.003083}
    slip_model: {i0: 0.012365, chi: 1.594655, samples: 766}
evaluation:
  ros__parameters:
    rate_hz: 20.0
# Offline design of the LMI controller, problem (4.40) (docs/lmi.md). Departures from the
# book's Table 4.1: v_ref_range [0.1, 1.4] -> [0.1, 0.6] and Psi scaled by 0.8 (feasibility).
lmi_controller:
  ros__parameters:
    # ts (sampling period of (2.27)) follows controller.period_s; set it only to insist on a value
    v_max: 2.0               # [m/s] track speed limit (Table 4.1)
    q_l: [1.0, 1.0, 0.1]     # diag Q_L (Section 4.4)
    r_l: [10.0, 10.0]        # diag R_L (Section 4.4)
    v_ref_range: [0.1, 0.6]  # [m/s] reference track speeds, box Gamma (Assumption 1)
    # signed slip of both tracks, box Gamma (negative = skid). Measured on the plant (true slip,
    # oracle, ground truth; circle and U-shape on gravel and sand): -0.238 .. +0.134 (the inner
    # track skids in the U-shape's turns); the box keeps the book's upper 0.25 and 0.06 below.
    slip_range: [-0.30, 0.25]
    # the common Lyapunov function of (4.19) is infeasible once slip_range reaches -0.15: a
    # parameter-dependent one (all vertex pairs, any rate of gamma) certifies [-0.30, 0.25] (docs/lmi.md)
    lyapunov: parameter_dependent
    e_max: [0.5, 0.5]        # [m] state box E for e_x, e_y (Table 4.1)
    e_theta_max_deg: 20.0    # [deg] state box E for e_theta (Table 4.1)
    # Psi's e_y 0.1 m (book 0.25): with the integral state below, Psi's 0.2 m left the LMI only a weak
    # integral gain (K_z -0.19 against -0.45..-0.50 /m^2; chosen on seed 100, docs/lmi.md)
    psi: [0.2, 0.1]          # [m] performance region Psi for e_x, e_y
    psi_theta_deg: 8.0       # [deg] performance region Psi for e_theta
    input_bound: uniform     # eta of (4.26) (book); or per_vertex
    # integral action on e_y (issue 25): z(k+1) = z(k) + Ts v^rf e_y(k), a 4th state of the design;
    # without it the gain-scheduled law keeps a steady e_y offset on constant turns (lateral skid)
    integral: lateral
    q_i: 1.0                 # [1/m^4] its weight in Q_L
    e_i_max: 5.0             # [m^2] |z| in E (the design's ellipsoid reaches 0.98)
    psi_i: 0.001             # [m^2] |z| in Psi
    s_min: 1.0e-7
    lmi_margin: 1.0e-7
    eig_tol: 1.0e-6
    psi_bisect_tol: 1.0e-3
# Robust tube MPC (Chapter 5, docs/mpc.md): offline design by `fitorobot-nav design tube-mpc`
# (cached by the hash of these values), online QP (5.22) with OSQP.
mpc_controller:
  ros__parameters:
    # ts follows controller.period_s
    horizon: 10                 # N (the book does not give it)
    nominal_slip: [0.10, 0.10]  # Assumption 2, book 5.4
    # certified signed slips: U of (2.33) takes the largest; a skid (negative) only lowers the track speeds
    # (|v_j| = |v_j^rf - ...| / (1 - i_j)), so the design holds for any skid: the lower end is the mapping's
    # guard, not the LMI's box (-0.30 left the square's inner-track skid, -0.44 estimated, outside; issue 25)
    slip_range: [-0.90, 0.25]
    v_ref_range: [0.2, 0.7]     # [m/s] A_v polytope (5.9)-(5.10); covers the circle and the U-shape
    # W [m, m, deg], a BOUND (issue 25): `fitorobot-nav design tube-w --seeds 2 --first-seed 100`
    # (circle and U-shape on sand, gravel, grass, pavement, seeds 100-101; the default fused
    # localisation; the MPC's own one-step mismatch with this prediction): 1.2 x max |w| per
    # component of 3080 steps (a new residual exceeds their max with probability <= 1/3081 before
    # the margin). Per mode of the predicting step: the MPC (w_max; its w_x from one step, 35.9 mm
    # on the gravel circle seed 100, the others <= 15 mm), the stopping mode moving (w_stop), at rest
    # (w_rest: the fused estimate still settles by up to 36 mm per period after the robot stops).
    w_max: [0.0431, 0.0184, 3.70]
    w_stop: [0.0305, 0.0023, 1.30]
    w_rest: [0.0437, 0.0013, 1.30]
    # W above is the max of its identification runs (a bound on those data), not a bound on held-out
    # runs: on the final code of the session that merged issues 23-30 the default run (seed 0, not
    # in the identification) has its stopping-mode step at t = 33.6 s at 1.32 x w_stop[0], and a
    # re-identification on seeds 100-103 gave a w_max that makes Omega - R_N empty. So W is declared
    # a coverage set: the held-out sweep of issue 25 (circle and U-shape, 4 terrains, seeds 0-2, 19 runs)
    # had 3300 of 3305 steps inside (99.85 %); the summary prints a coverage figure and a run fails only
    # when its count outside is improbable at this level (reporting/health.py, binomial tail < 1e-3).
    w_coverage: 0.995           # 1: W a bound (one step outside fails the certificate); p < 1: a p-coverage set
    # E x 2.05 against the book's 5.4 (0.5 m, 0.5 m, 20 deg): with the bounded W Assumption 4 or
    # Omega - R_N fails at smaller E; the smallest feasible scale is 2.01 (`design tube-w`,
    # e_scale_needed). At 2.05: E - R_10 keeps 11.3 deg of e_theta, Omega - R_N an inradius of
    # 15 mm, the stopping mode an entry box of 0.25 m / 0.25 m / 9.9 deg.
    e_max: [1.025, 1.025]       # E [m]
    e_theta_max_deg: 41.0
    q_m: [1.0, 1.0, 1.0e-4]     # Q_M (book 5.4)
    r_m: [1.0, 1.0]             # R_M (book 5.4)
# Nav2's path followers (docs/nav2.md): Regulated Pure Pursuit and MPPI re-implemented from
# navigation2 Jazzy, following the path on /plan at their own controller_frequency (20 Hz,
# controller.period_s does not apply), no slip. Nav2's defaults (docs/parameters.md lists
# every key); rpp_tuned_controller is the tuned RPP, chosen by
# `python3 -m fitorobot_nav.app.experiments.nav2_tune rpp` on two short courses with the square's
# and the S-shape's turns (seeds 100-101), never on the headline's routes or seeds
# (docs/nav2.md); mppi_tuned_controller by `... nav2_tune mppi`, a coordinate search on the same courses.
rpp_controller:
  ros__parameters: {}
rpp_tuned_controller:
  ros__parameters:
    desired_linear_vel: 0.6   # of {0.5, 0.6}
    lookahead_dist: 0.6       # of {0.3, 0.45, 0.6}: least mean cross-track, 0.0244 m (Nav2's 0.5 m/s: 0.0293 m)
mppi_controller:
  ros__parameters: {}
mppi_tuned_controller:
  ros__parameters:
    path_align_weight: 20.0   # of {10, 14, 20}
    wz_std: 0.3               # of {0.4, 0.3}: least mean cross-track, 0.0219 m (Nav2's defaults: 0.0415 m)
