# Book, Chapter 3 Experiment 2: three 80 m legs joined by two 20 m legs (about 290 m).
description: "S-shape: 80 m, left, 20 m, left, 80 m, right, 20 m, right, 80 m at 0.45 m/s"
accel: 0.3
segments:
  - {v_r: 0.45, v_l: 0.45, length_m: 78.0}
  - {v_r: 0.55, v_l: 0.35, angle_deg: 90.0}
  - {v_r: 0.45, v_l: 0.45, length_m: 18.0}
  - {v_r: 0.55, v_l: 0.35, angle_deg: 90.0}
  - {v_r: 0.45, v_l: 0.45, length_m: 78.0}
  - {v_r: 0.35, v_l: 0.55, angle_deg: -90.0}
  - {v_r: 0.45, v_l: 0.45, length_m: 18.0}
  - {v_r: 0.35, v_l: 0.55, angle_deg: -90.0}
  - {v_r: 0.45, v_l: 0.45, length_m: 78.0}
