# The field route (issue 23): 106 m through pavement, gravel, sand and grass, turns of 2-8 m
# radius, straights, an S-bend, 0.3-0.8 m/s, 10 m with only the left track on sand.
description: "field route, 106 m over a terrain map (config/terrain_maps/field.yaml)"
path: paths/field.csv
terrain_map: field
