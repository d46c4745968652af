# An example sweep (docs/sweep.md): 3 surfaces x 2 grids x 2 seeds x 2 methods = 24 cases,
# 12 simulated surveys (the second method re-estimates each survey's contacts).
#   palpate sweep models/sweeps/example.yaml --out out/sweep --workers 2
scenario: ../scenarios/default.yaml       # base scenario, relative to this file
surfaces:
  - name: convex_peak                     # a named truth surface
  - name: tilted_plane
  - mesh: ../../data/ycb/005_tomato_soup_can.obj   # a mesh file with its placement
    label: soup_can_mesh
    overrides:                            # as models/scenarios/ycb_soup_can.yaml
      surface.mesh_rpy_deg: [90, 0, 0]    # lying on its side, axis along y
      surface.centre: [0.13, 0.0]
      survey.region: [0.124, -0.03, 0.136, 0.03]
      survey.safe_height_m: 0.09          # the crest is 68 mm above the table
      plant.time_step: 0.004              # the scanned mesh wants the finer step
grids: [2x2, 3x3]
seeds: [0, 1]
methods: [gp, thesis-m2]
overrides:                                # every case
  survey.dwell_s: 0.4
