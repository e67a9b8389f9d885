# The recommended configuration of seed 002 (Ch. 7.8, Table 7 design values):
# the same kinematic concept built to its design geometry, with interferometric
# leg measurement and super-precision joints. SI units (m, rad). The thesis gives
# no new geometry, so the nominal design geometry is used: see each value.
name: recommended
description: >-
  Design geometry (vertical pivot lines on an equilateral triangle, equal beam
  angles), triple-beam laser interferometers on the legs, super-precision
  spherical joints, Zaber stages for motion only.
# Vertical pivot lines at 60/180/300 deg azimuth on the circle of radius
# 0.2650 m (the prototype's mean distance of its lines from their centroid).
pivot_lines:
  - {g: 0.1325000, h: 0.0, m: 0.2294967320, n: 0.0}     # a at 60 deg
  - {g: -0.2650000, h: 0.0, m: 0.0, n: 0.0}          # b at 180 deg
  - {g: 0.1325000, h: 0.0, m: -0.2294967320, n: 0.0}    # c at 300 deg
# Equal beam angles: the mean of Table 4, 68.643 deg (design intent: equal).
beta_ab: 1.1980464
beta_bc: 1.1980464
beta_ca: 1.1980464
dead_distance: [0.290, 0.290, 0.290]   # design value; interferometer zero set at d
leg_min: 0.330
leg_max: 0.500
joint_swing_max: 0.6981317    # 40 deg (super-precision SRJ class, same swing)
reference_heights: [0.0, 0.0, 0.0]
envelope_centre: [0.0, 0.0, -0.3090]   # tip at the reference pose, rounded
envelope_size: 0.100
stage:
  z_min: -0.150
  z_max: 0.150
  microstep: 9.921875e-08
  max_speed: 0.004
  max_acceleration: 0.05
  accuracy: 9.0e-05            # the Zaber's own positioning: it only moves the carriage; the height the
  repeatability: 2.5e-06       # estimator reads is an encoder's, Table 7 z_i +-0.1 um (diagrams/scenarios/recommended.yaml)
  backlash: 5.0e-06            # datasheet
  continuous_thrust: 100.0
  peak_thrust: 300.0
laser:                # triple-beam interferometer per leg (Ch. 7.8), Table 7:
  model: interferometer  # r_i +-0.02 um; 200 mm travel kept so the workspace
  measuring_range: 0.200  # is the prototype's.
  start_of_range: 0.060
  linearity: 2.0e-08
  resolution_averaged: 2.0e-08
  resolution_750hz: 2.0e-08
  rate: 750.0
  digital_bits: 14
probe:                # Table 5 design value for the probe: 0.08 um
  repeatability_2sigma: 8.0e-08
  pretravel_variation: 8.0e-08
  stylus_ball_radius: 0.002
  stylus_length: 0.021
  overtravel_xy: 0.3839724
  overtravel_z: 0.0055
  trigger_force: 0.12
