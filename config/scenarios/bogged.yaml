# A straight into a snow patch the robot cannot cross (it high-centres): the run must end
# "failed_to_make_progress" (Nav2's progress checker: 0.5 m within 10 s), exit code 4.
description: "bogged: a straight into a snow patch (config/terrain_maps/bogged.yaml)"
path: paths/bogged.yaml
terrain_map: bogged
