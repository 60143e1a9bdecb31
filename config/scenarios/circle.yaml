# Book, Section 4.4.1 Experiment 1: v_r^rf = 0.6, v_l^rf = 0.5 m/s (R = 2.75 m), ~18 m.
description: "Circle, v_r^rf 0.6 / v_l^rf 0.5 m/s, one lap and a little more (about 18 m)"
accel: 0.5
segments:
  - {v_r: 0.6, v_l: 0.5, angle_deg: 375.0}
