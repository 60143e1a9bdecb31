# An example waypoint file (`fitorobot-nav run --path config/paths/example.yaml`): x, y in
# metres in the world frame, an optional speed [m/s] for the leg that starts at the point.
# A lap of a 12 m x 6 m yard with rounded corners, a slow stretch and a stop at the gate.
description: "yard lap: 12 m x 6 m, corners rounded by the planner, a slow stretch at 0.3 m/s"
points:
  - {x: 0.0, y: 0.0, speed: 0.5}
  - {x: 12.0, y: 0.0}
  - {x: 12.0, y: 6.0, speed: 0.3}
  - {x: 4.0, y: 6.0, speed: 0.6}
  - {x: 0.0, y: 3.0}
  - {x: 0.0, y: 1.5}
