# A straight across a snow patch (config/terrains/snow.yaml, Wong's Table 2.3) on gravel: the
# tracks would sink 19 cm, deeper than the belly clearance; the robot high-centres and stops.
description: "gravel with a 6 m snow patch across the route"
default: gravel
regions:
  - {name: snow patch, soil: snow, polygon: [[10, -3], [16, -3], [16, 3], [10, 3]]}
