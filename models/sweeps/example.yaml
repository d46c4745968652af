# An example sweep (docs/sweep.md): 2 surfaces x 2 grids x 2 seeds x 2 methods = 16 cases,
# 8 simulated surveys (the methods re-estimate each survey's contacts).
#   palpate sweep models/sweeps/example.yaml --out out/sweep --workers 2
scenario: ../scenarios/fast.yaml     # relative to this file; empty: the built-in defaults
surfaces:
  - name: convex_peak
  - name: ycb_soup_can
    overrides: {survey.safe_height_m: 0.09}   # the can stands 6.7 cm tall
grids: [2x2, 3x3]
seeds: [0, 1]
methods: [gp, thesis-m2]
overrides:
  survey.dwell_s: 0.4
