# A very soft patch: snow. Soil for the dynamic plant (plant.model: terramechanics), used by
# terrain maps (config/terrain_maps/) only: not a --terrain choice.
# Bekker and Mohr-Coulomb values: snow (U.S.), Wong, Theory of Ground Vehicles (4th ed.,
# 2008), Table 2.3 "Terrain values" (n 1.6, k_c 4.37 kN/m^(n+1), k_phi 196.72 kN/m^(n+2),
# c 1.03 kPa, phi 19.7 deg). K: 2.5 cm (the top of Wong's range for loose ground, Section 2.4).
# Under Fitorobot's tracks (15.3 kPa) it sinks z0 = (p / k)^(1/n) = 19 cm, deeper than the
# assumed belly clearance (plant.belly_clearance_m, 10 cm): the belly carries the rest of the
# load and drags (docs/plant.md), so the robot bogs down.
name: snow
median_slip: 0.3          # the kinematic plant's slip process (not used by terrain maps)
sigma_common: 0.02
sigma_track: 0.004
tau_s: 3.0
slip_min: 0.0
slip_max: 0.9
turn_gain: 0.0
texture: sand
soil:
  cohesion_kpa: 1.03
  friction_angle_deg: 19.7
  shear_modulus_m: 0.025
  n: 1.6
  k_c_kn: 4.37
  k_phi_kn: 196.72
  rolling_resistance: 0.0
  variation_std: 0.1
  variation_length_m: 4.0
  slope_deg: 0.0
  slope_heading_deg: 0.0
