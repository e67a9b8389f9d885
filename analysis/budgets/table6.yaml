# Error budget of the prototype used for the thesis's error modelling
# (seed 002, Ch. 7.4, Table 6). SI units: metres, radians.
# Distributions: Table 6 gives bare bounds +-e. By the GUM (4.3.7) a bound with
# no further knowledge is a rectangular distribution, sigma = e/sqrt(3); this is
# also what the thesis's own Monte-Carlo draws (Appendix B-5, uniform in +-e).
# The thesis's analytical model (eq. 35) instead took sigma = e/3; use
# `--eq35` (budgets.as_eq35) to reproduce that reading.
name: table6
description: >-
  Prototype error budget of Table 6 (Ch. 7.4): pivot coordinates, pivot heights,
  laser reading, dead distance, Abbe, cosine and beam angles.
terms:
  - source: x_i
    description: pivot x coordinate (joint run-out, runner-block parallelism, line identification)
    affects: [pivot_x]
    value: 50.0e-6
    distribution: rectangular
    comment: "Table 6: x_i +-50 um."
  - source: y_i
    description: pivot y coordinate (as x_i)
    affects: [pivot_y]
    value: 50.0e-6
    distribution: rectangular
    comment: "Table 6: y_i +-50 um."
  - source: z_i
    description: pivot height as used by the tip computation (stage reading)
    affects: [stage_z]
    value: 250.0e-6
    distribution: rectangular
    comment: >-
      Table 6: z_i +-250 um. The thesis lumps every z error (run-out, backlash,
      deformation, the law-of-cosines chain) into z_i and treats z_i as an
      independent input; here it is the error of the stage reading of z_i: the
      trilateration and fused estimators read all three stages, the sequential
      estimator only its stationary one (its other two heights come from the
      law of cosines and carry their own, computed, error).
  - source: pivot_z_geometric
    description: pivot z offset from its nominal line (joint run-out in z)
    affects: [pivot_z]
    value: 0.0
    distribution: rectangular
    comment: "Not separate in Table 6 (included in z_i, above)."
  - source: r_i
    description: laser distance reading (optoNCDT 1302)
    affects: [leg]
    value: 50.0e-6
    distribution: rectangular
    comment: "Table 6: r_i +-50 um."
  - source: d_i
    description: dead distance d_i = l_i - r_i (Ch. 6.2.4 identification)
    affects: [leg]
    value: 110.0e-6
    distribution: rectangular
    comment: "Table 6: d_i +-110 um (Ch. 6.2.4: sigma 0.107-0.126 mm over 10 positions)."
  - source: alpha_i
    description: Abbe angle of the laser axis (Ch. 6.2.5), leg error offset*tan(alpha)
    affects: [abbe]
    value: 3.4906585e-4
    offset: 200.0e-6
    distribution: rectangular
    comment: "Table 6: alpha_i +-0.02 deg, offset_i 200 um (Ch. 6.2.5: <= 0.2 mm)."
  - source: theta_i
    description: cosine angle of the laser to the leg (Ch. 6.2.6), leg error r(cos(theta)-1)
    affects: [cosine]
    value: 3.4906585e-4
    distribution: rectangular
    comment: "Table 6: theta_i +-0.02 deg."
  - source: beta_i
    description: angles between the beams (deformation of the tetrahedron)
    affects: [beta]
    value: 8.7266463e-4
    distribution: rectangular
    comment: >-
      Table 6: beta_i +-0.05 deg. Enters the estimators that use the beam
      angles (sequential, fused); the trilateration does not use them.
  - source: probe
    description: touch-trigger probe
    affects: [tip_x, tip_y, tip_z]
    value: 0.0
    distribution: rectangular
    comment: "Not in Table 6: Ch. 4.5.1 leaves the probe out of the error model."
