# A 25 m straight at 0.5 m/s that crosses the snow patch of config/terrain_maps/bogged.yaml.
points:
  - {x: 0.0, y: 0.0, speed: 0.5}
  - {x: 25.0, y: 0.0}
