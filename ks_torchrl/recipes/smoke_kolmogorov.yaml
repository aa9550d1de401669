# A tiny run of Kolmogorov flow for tests: 32 x 32 modes, a 4 x 4 lattice, the local actor on the agents' keys.
base: smoke_local
name: smoke_kolmogorov
env:
  system: kolmogorov
  target: laminar
  scheme: etdrk2
  L: 22.0
  N: 64
  n_actuators: 4
  n_sensors: 4
  actuator_normalisation: peak
  action_bound: 3.0
  control_interval: 10
  divergence_threshold: 100.0
  frame_stack: 1
  grid: [32, 32]
  bank_transient: 5.0
  bank_sample: 5.0
  actuator_lattice: [4, 4]
  sensor_lattice: [4, 4]
network:
  local_window: 3
