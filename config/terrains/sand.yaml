# Slip process for sand (median from the book's Table 2.1); see fitorobot_nav/core/sim/terrain.py.
name: sand
median_slip: 0.12
sigma_common: 0.02
sigma_track: 0.004
tau_s: 3.0
slip_min: 0.0
slip_max: 0.3
turn_gain: 0.0
texture: sand
