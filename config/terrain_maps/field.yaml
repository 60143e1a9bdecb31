# The field route's ground (config/paths/field.csv, scenario field): gravel by default, regions
# of other soils (config/terrains/), a later region covering an earlier one. Coordinates in
# metres in the world frame. On the north straight (x = 20 m) the sand strip lies under the
# left track only (its centre line at x = 19.75 m), the right one (x = 20.25 m) stays on gravel.
description: "field route: pavement, gravel, a split sand strip, grass, a sand hairpin"
default: gravel
regions:
  - {name: first straight, soil: pavement, polygon: [[-2, -2], [13, -2], [13, 2], [-2, 2]]}
  - {name: split strip, soil: sand, polygon: [[19.3, 8], [20.0, 8], [20.0, 18], [19.3, 18]]}
  - {name: north meadow, soil: grass, polygon: [[2.5, 20.5], [25, 20.5], [25, 26], [2.5, 26]]}
  - {name: hairpin, soil: sand, polygon: [[-8, 16], [-4, 16], [-4, 22], [-8, 22]]}
  - {name: road, soil: pavement, polygon: [[-3, 16], [10, 16], [10, 18.2], [-3, 18.2]]}
  - {name: last stretch, soil: grass, polygon: [[17.5, 2], [19.25, 2], [19.25, 8], [17.5, 8]]}
