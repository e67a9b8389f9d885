# Error sources of a state-of-the-art build (seed 002, Ch. 6.2.7, Table 5
# "Design Values": manufacturers' claims). SI units. "nano meter" in Table 5
# is taken as 1 nm; "0" as 0. Table 5 has no laser term: the interferometer of
# Table 7 (r_i +-0.02 um) is added. Bare bounds are rectangular (GUM 4.3.7).
name: table5_design
description: >-
  Table 5 design values (state-of-the-art components), completed with the
  interferometer reading of Table 7.
terms:
  - source: es_i
    description: spherical-joint run-out
    affects: [pivot_x, pivot_y, pivot_z]
    value: 1.0e-6
    distribution: rectangular
    comment: "Table 5 design: es_i 1 um (Ch. 7.8 quotes < 0.1 um for super-precision SRJ)."
  - source: eb_i
    description: runner-block parallelism
    affects: [pivot_x, pivot_y]
    value: 1.0e-9
    distribution: rectangular
    comment: "Table 5 design: 'nano meter', taken as 1 nm."
  - source: em_i
    description: motor backlash / pivot-height reading
    affects: [stage_z]
    value: 1.0e-9
    distribution: rectangular
    comment: "Table 5 design: 'nano meter', taken as 1 nm."
  - source: ed_i
    description: dead distance
    affects: [leg]
    value: 1.0e-9
    distribution: rectangular
    comment: "Table 5 design: 1 nm."
  - source: er_i
    description: leg measurement (laser interferometer)
    affects: [leg]
    value: 0.02e-6
    distribution: rectangular
    comment: "NOT in Table 5 (added): Table 7 design r_i +-0.02 um."
  - source: eabbe
    description: Abbe error, leg error offset*tan(alpha)
    affects: [abbe]
    value: 2.4240684e-7
    offset: 10.0e-6
    distribution: rectangular
    comment: "Table 5 design: angle 0.05 arcsec, offset 10 um."
  - source: ecos
    description: cosine error
    affects: [cosine]
    value: 0.0
    distribution: rectangular
    comment: "Table 5 design: 0."
  - source: ebeta_i
    description: beam-angle error
    affects: [beta]
    value: 0.0
    distribution: rectangular
    comment: "Table 5 design: 0 (a rigid, calibrated tetrahedron)."
  - source: ep
    description: touch-trigger probe
    affects: [tip_x, tip_y, tip_z]
    value: 0.08e-6
    distribution: normal
    coverage_factor: 2.0
    comment: "Table 5 design: ep 0.08 um, read as 2 sigma like the TP8's datasheet figure."
