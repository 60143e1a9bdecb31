# Slip process for gravel (median from the book's Table 2.1); see fitorobot_nav/core/sim/terrain.py.
name: gravel
median_slip: 0.045
sigma_common: 0.01
sigma_track: 0.003
tau_s: 3.0
slip_min: 0.0
slip_max: 0.3
turn_gain: 0.0
texture: gravel
