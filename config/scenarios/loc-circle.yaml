# Book, Chapter 3 Experiment 3: a circle driven for about 65 m (here R = 2.25 m at 0.45 m/s, ~4.6 laps).
description: "Localisation circle: v_r^rf 0.5 / v_l^rf 0.4 m/s, about 65 m"
accel: 0.3
segments:
  - {v_r: 0.5, v_l: 0.4, angle_deg: 1655.0}
