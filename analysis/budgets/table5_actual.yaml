# Error sources of the prototype as built (seed 002, Ch. 6.2.7, Table 5
# "Actual Values": manufacturers' figures for the devices used). SI units.
# Table 5 lists no laser term and no stage-reading term; both are needed by the
# estimators and are added below from the thesis and the datasheets (marked).
# Bare bounds are rectangular (GUM 4.3.7); the probe's figure is a 2-sigma
# datasheet value (normal, k = 2).
name: table5_actual
description: >-
  Table 5 actual values (prototype components), completed with the laser
  reading (Table 6) and the stage accuracy (Zaber datasheet).
terms:
  - source: es_i
    description: spherical-joint run-out (standard-precision SRJ)
    affects: [pivot_x, pivot_y, pivot_z]
    value: 1.5e-6
    distribution: rectangular
    comment: "Table 5: es_i 1.5 um, affects x_i, y_i, z_i (drawn independently per coordinate)."
  - source: eb_i
    description: runner-block parallelism
    affects: [pivot_x, pivot_y]
    value: 40.0e-6
    distribution: rectangular
    comment: "Table 5: eb_i 40 um, affects x_i, y_i."
  - source: em_i
    description: motor backlash
    affects: [stage_z]
    value: 1.0e-6
    distribution: rectangular
    comment: "Table 5: em_i 1 um (datasheet; the thesis measured ~45 um in use, Ch. 6.2.8)."
  - source: stage_accuracy
    description: stage position accuracy (Zaber T-LSR300A, unidirectional)
    affects: [stage_z]
    value: 90.0e-6
    distribution: rectangular
    comment: >-
      NOT in Table 5 (added): Appendix D-2 datasheet, 90 um. The thesis does
      not use the stage readings for the tip (Ch. 6.2.8), but the trilateration
      and fused estimators do.
  - source: ed_i
    description: dead distance (manufacturing limitation)
    affects: [leg]
    value: 150.0e-6
    distribution: rectangular
    comment: "Table 5: ed_i 150 um."
  - source: er_i
    description: laser distance sensor reading
    affects: [leg]
    value: 50.0e-6
    distribution: rectangular
    comment: >-
      NOT in Table 5 (added): the thesis's own figure, Table 6 r_i +-50 um.
      (The ILD1302-200 datasheet linearity, 0.2 % of 200 mm = 400 um, is larger.)
  - source: eabbe
    description: Abbe error, leg error offset*tan(alpha)
    affects: [abbe]
    value: 2.4240684e-4
    offset: 200.0e-6
    distribution: rectangular
    comment: "Table 5: ~50 nm = 0.2 mm * tan(50 arcsec) (Ch. 6.2.5)."
  - source: ecos
    description: cosine error, leg error r(cos(theta)-1)
    affects: [cosine]
    value: 4.1209163e-4
    distribution: rectangular
    comment: "Table 5: ~20 nm: theta = 85 arcsec (0.1 mm at 250 mm, Ch. 6.2.6)."
  - source: ebeta_i
    description: beam-angle error from deformation of the tetrahedron
    affects: [beta]
    value: 2.08e-4
    distribution: rectangular
    comment: >-
      Table 5: e_beta 70 um, affects z_in, z_ip. Read as the error of the
      pivot-to-pivot distance D_ij that the law of cosines gives; converted to
      an angle with dD/dbeta = l_i l_j sin(beta)/D = 0.336 m/rad at the
      prototype's reference pose: 70 um / 0.336 m = 2.08e-4 rad (0.0119 deg).
  - source: ep
    description: touch-trigger probe (Renishaw TP8) repeatability
    affects: [tip_x, tip_y, tip_z]
    value: 0.5e-6
    distribution: normal
    coverage_factor: 2.0
    comment: "Table 5: ep 0.5 um; the TP8 datasheet states it as 2 sigma (Appendix D-1)."
