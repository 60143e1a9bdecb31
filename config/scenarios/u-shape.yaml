# Book, Section 4.4.1 Experiment 2: at most 0.3 m/s, ~30 m, two 90-degree turns.
# The left track slows to 0.2 m/s in the turns (R = 1.25 m), the right stays at 0.3.
description: "U-shape: 10 m, left 90 deg, 6 m, left 90 deg, 10 m at <= 0.3 m/s (about 30 m)"
accel: 0.3
segments:
  - {v_r: 0.3, v_l: 0.3, length_m: 10.0}
  - {v_r: 0.3, v_l: 0.2, angle_deg: 90.0}
  - {v_r: 0.3, v_l: 0.3, length_m: 6.0}
  - {v_r: 0.3, v_l: 0.2, angle_deg: 90.0}
  - {v_r: 0.3, v_l: 0.3, length_m: 10.0}
