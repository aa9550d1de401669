# L88_E2 at L = 220: 40 actuators and 40 sensors, E2 tiled ten times, N = 640.
base: L88_E2
name: L220_E2
env:
  L: 220.0
  N: 640
  n_actuators: 40
  n_sensors: 40
