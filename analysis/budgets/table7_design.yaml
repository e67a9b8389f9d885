# Design error budget of the recommended configuration (seed 002, Ch. 7.8,
# Table 7 "Design values"). SI units: metres, radians. Bare bounds +-e are
# rectangular (GUM 4.3.7), sigma = e/sqrt(3); see table6.yaml for the thesis's
# eq. 35 reading (sigma = e/3, `--eq35`).
name: table7_design
description: >-
  Table 7 design values: super-precision joints and slides, interferometric
  legs (triple-beam interferometer), small Abbe offset.
terms:
  - source: x_i
    description: pivot x coordinate (super-precision spherical joint, sliding bearings)
    affects: [pivot_x]
    value: 0.1e-6
    distribution: rectangular
    comment: "Table 7 design: x_i +-0.1 um."
  - source: y_i
    description: pivot y coordinate
    affects: [pivot_y]
    value: 0.1e-6
    distribution: rectangular
    comment: "Table 7 design: y_i +-0.1 um."
  - source: z_i
    description: pivot height as read (stage position)
    affects: [stage_z]
    value: 0.1e-6
    distribution: rectangular
    comment: >-
      Table 7 design: z_i +-0.1 um. This needs a pivot-height measurement of
      that class (a linear encoder on each stage); the Zaber stages alone
      (90 um accuracy) cannot deliver it.
  - source: pivot_z_geometric
    description: pivot z offset from its nominal line
    affects: [pivot_z]
    value: 0.0
    distribution: rectangular
    comment: "Not separate in Table 7 (included in z_i)."
  - source: r_i
    description: leg measurement (triple-beam laser interferometer)
    affects: [leg]
    value: 0.02e-6
    distribution: rectangular
    comment: "Table 7 design: r_i +-0.02 um."
  - source: d_i
    description: dead distance
    affects: [leg]
    value: 0.01e-6
    distribution: rectangular
    comment: "Table 7 design: d_i +-0.01 um."
  - source: alpha_i
    description: Abbe angle, leg error offset*tan(alpha)
    affects: [abbe]
    value: 8.7266463e-5
    offset: 0.5e-6
    distribution: rectangular
    comment: "Table 7 design: alpha_i +-0.005 deg, offset 0.5 um."
  - source: theta_i
    description: cosine angle, leg error r(cos(theta)-1)
    affects: [cosine]
    value: 8.7266463e-5
    distribution: rectangular
    comment: "Table 7 design: theta_i +-0.005 deg."
  - source: beta_i
    description: angles between the beams
    affects: [beta]
    value: 8.7266463e-5
    distribution: rectangular
    comment: "Table 7 design: beta_i +-0.005 deg (sequential and fused only)."
  - source: probe
    description: touch-trigger probe
    affects: [tip_x, tip_y, tip_z]
    value: 0.0
    distribution: rectangular
    comment: "Not in Table 7 (the thesis's error model leaves the probe out); Table 5 design gives 0.08 um."
