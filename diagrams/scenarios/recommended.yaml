# The recommended design (seed 002 Ch. 7.8, Table 7) measuring the 25 mm reference
# sphere: interferometers along the legs (the preset's laser spec) and stages whose
# height is known to Table 7's z_i +-0.1 um (an encoder on each carriage: the
# stage model's scale and per-move errors set to match; the Zaber stages' own
# 90 um accuracy would otherwise dominate everything). Everything else as
# default.yaml. Use: --scenario diagrams/scenarios/recommended.yaml, with
# --set as_built.budget=table7_design for the design's as-built twin.
machine: recommended
plant: multibody
time_step: 0.001
random_seed: 1
meshcat: false
initial_heights: []
components:
  ideal: false
  stage_backlash: false   # an encoder reads the carriage itself: the screw's play does not enter the reading
devices:
  motors:
    scale_error: 3.0e-7         # 0.1 um over the 300 mm travel (Table 7 z_i +-0.1 um)
    per_move_sigma: 0.05e-6     # half of Table 7's +-0.1 um
    per_move_bias: 0.0
  lasers:
    abbe_offset: 0.5e-6         # Table 7: offset 0.5 um (the beam on the leg's axis)
    abbe_angle: 8.7266463e-5    # Table 7 alpha_i +-0.005 deg
    cosine_angle: 8.7266463e-5  # Table 7 theta_i +-0.005 deg
workpieces:
  - name: reference_sphere
    kind: sphere
    position: [0.0022, 0.0001, -0.3300]
    radius: 0.0125
job:
  kind: sphere
  workpiece: reference_sphere
