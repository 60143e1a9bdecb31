# The book's exact model as the plant: the extended kinematic model (2.5) with the
# exogenous slip process of config/terrains/*.yaml (no lateral skid, no track-soil
# dynamics). `fitorobot-nav run --config config/plants/kinematic.yaml`; tests that check
# a controller against the model it was designed with use it.
plant:
  ros__parameters:
    model: kinematic
    plant:
      dt: 0.01   # the book's model as the earlier runs integrated it (its tests' figures)
