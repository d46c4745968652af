# palpate default scenario: the thesis experiment (chapter 5) in simulation.
# Every key is optional; the full list with meanings and units is palpate/diagrams/scenario.py
# (or `python -c "from palpate.diagrams.scenario import *; print(scenario_to_yaml(Scenario()))"`).
seed: 0
plant:
  time_step: 0.01                         # [s]; 2 ms: models/scenarios/precise.yaml
  discrete_contact_approximation: lagged
  contact_model: hydroelastic_with_fallback
surface:
  name: convex_peak                       # thesis surface 1 analogue (palpate.models.surfaces)
  centre: [0.15, 0.0]                     # [m] in W
  params: {base: 0.025}                   # relief zero 25 mm above the table
  mesh_cells: 30
module:                                   # Smooth-On VytaFlex 20 (Shore 20A) pad
  hydroelastic_modulus_Pa: 700000.0
  dissipation_s_per_m: 2.0
  tilt_stiffness_Nm_per_rad: 0.02
servo:
  kp_Nm_per_rad: 100.0
  kd_Nms_per_rad: 2.0
  q0: [0.0, -0.07, -0.04, 1.68]           # [rad] pad face down above the surface
survey:
  lines: 5
  points: 5
  region: [0.125, -0.025, 0.175, 0.025]   # x0, y0, x1, y1 [m] in W
  safe_height_m: 0.07
  descent_speed_mps: 0.012                # contact speed: docs/survey.md (bound, max_time_step)
  dwell_s: 0.5
  force_limit_N: 3.0
