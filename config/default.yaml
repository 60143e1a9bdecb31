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
    sensor_rate_hz: 50.0
    plant:
      dt: 0.01
      actuator: {tau_s: 0.25}
      encoder: {counts_per_rev: 4096, angle_noise_rad: 0.0005}
      slip_sensor: {noise_std: 0.01}
planner:
  ros__parameters:
    rate_hz: 20.0
    grid_dt: 0.01
controller:
  ros__parameters:
    period_s: 0.35  # Ts of the book
    input_timeout_s: 1.0
    gains: {xi: 0.6, beta: 1.0, kappa2_min: 0.001, slip_max: 0.6}
track_loops:
  ros__parameters:
    rate_hz: 50.0
    timeout_s: 1.0
    pi: {kp: 1.0, ki: 4.0, anti_windup: back-calculation, kt: 4.0, u_min: -1.0, u_max: 1.0, feedforward: 0.5}
localiser:
  ros__parameters:
    slip_tau_s: 0.78  # the book's low-pass time constant (Section 2.7.2)
evaluation:
  ros__parameters:
    rate_hz: 20.0
