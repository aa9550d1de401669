# The KS500 plant of Peitz et al. (2024): L = 500, 200 actuators and sensors as L200's (spacing 2.5),
# N = 640 (L200's 1.28 points per unit length). A policy trained at L = 200 runs here by
# `ks-torchrl evaluate checkpoint=<L200 policy> plant=L500`.
base: L200
name: L500
env:
  L: 500.0
  N: 640
  n_actuators: 200
  n_sensors: 200
