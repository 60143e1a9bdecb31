# Book, Chapter 3 Experiment 1: a 55 m x 20 m square at 0.45 m/s (about 150-160 m).
description: "Square 55 m x 20 m at 0.45 m/s with 1.1 m-radius corners"
accel: 0.3
segments:
  - {v_r: 0.45, v_l: 0.45, length_m: 53.0}
  - {v_r: 0.55, v_l: 0.35, angle_deg: 90.0}
  - {v_r: 0.45, v_l: 0.45, length_m: 18.0}
  - {v_r: 0.55, v_l: 0.35, angle_deg: 90.0}
  - {v_r: 0.45, v_l: 0.45, length_m: 53.0}
  - {v_r: 0.55, v_l: 0.35, angle_deg: 90.0}
  - {v_r: 0.45, v_l: 0.45, length_m: 18.0}
  - {v_r: 0.55, v_l: 0.35, angle_deg: 90.0}
