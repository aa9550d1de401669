# L200's plant made 300 units long: 120 actuators and sensors (spacing 2.5), N = 384 (1.28 points per
# unit length). A length no recipe trains at: the transfer of an L200 policy,
# `ks-torchrl evaluate checkpoint=<L200 policy> plant=L300`.
base: L200
name: L300
env:
  L: 300.0
  N: 384
  n_actuators: 120
  n_sensors: 120
