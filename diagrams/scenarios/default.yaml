# Default scenario: the thesis prototype measuring a 25 mm reference sphere.
# SI units (m, s). Load with diagrams.scenario.load_scenario(); override any
# field with "key.sub=value" (e.g. components.ideal=true, plant=kinematic).
machine: thesis_prototype
plant: multibody          # multibody | kinematic
time_step: 0.001          # plant step [s] (SAP, 1 ms)
random_seed: 1            # seeds every device's random generator
meshcat: false
initial_heights: []       # [] = the preset's reference heights (all stages at mid-travel)
components:
  ideal: false            # true: every device exact (regression switch)
workpieces:
  # 25 mm reference sphere, centre 21 mm below the envelope centre
  # (0.0022, 0.0001, -0.3090): its top (tip at z = -0.3155) and its equator
  # (tip 14.5 mm off the centre, z = -0.330) lie inside the 100 mm envelope,
  # and kinematics.inverse reaches the whole upper hemisphere with stage
  # heights in [-34, +24] mm, tilt < 3.1 deg, lasers 112-120 mm.
  - name: reference_sphere
    kind: sphere
    position: [0.0022, 0.0001, -0.3300]
    radius: 0.0125
job:
  kind: sphere
  workpiece: reference_sphere
