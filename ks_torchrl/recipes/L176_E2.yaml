# L88_E2 at L = 176, a length no recipe trains at: 32 actuators and 32 sensors, E2 tiled eight times,
# N = 512 (64 points per 22 units). `ks-torchrl evaluate checkpoint=L88_E2 plant=L176_E2` runs the
# shipped policy there unchanged.
base: L88_E2
name: L176_E2
env:
  L: 176.0
  N: 512
  n_actuators: 32
  n_sensors: 32
