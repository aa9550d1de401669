# Kolmogorov flow (Chandler & Kerswell 2013: Re = 40, forcing sin(4 y) e_x on the 2 pi box, turbulent) steered to
# its laminar state by an 8 x 8 lattice of Gaussian vorticity sources (peak 1, sigma a quarter of the spacing,
# amplitudes bounded by 3), read by point vorticity probes at the sources, an action every 0.1 time units
# (10 ETDRK2 steps of 0.01), 64 x 64 modes. One local actor shared by every source reads the 3 x 3 probes
# around it and the laminar state's readings there (the setpoint); the ddpg stage, model-free.
base: base
name: kolmogorov
env:
  system: kolmogorov
  target: laminar
  scheme: etdrk2
  actuator_normalisation: peak
  action_bound: 3.0
  control_interval: 10
  horizon: 200
  reward: log_distance
  near_target_fraction: 0.0
  action_cost: 0.0
  divergence_threshold: 100.0
  frame_stack: 1
  Re: 40.0
  forcing_wavenumber: 4
  box: [6.283185307179586, 6.283185307179586]
  grid: [64, 64]
  actuator_lattice: [8, 8]
  sensor_lattice: [8, 8]
loss:
  n_steps: 1
network:
  actor: local
  local_window: 3
  local_setpoint: true
  actor_hidden: [32, 32]
  actor_activations: [tanh, tanh]
  critic_keys: [observation]
  center_actor: false
exploration:
  param_noise: false
