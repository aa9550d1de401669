# Kolmogorov flow at Re = 40, n = 4 on the 2 pi box (64 x 64 modes), turbulent, steered to its laminar state
# by the 8 x 8 lattice of Gaussian vorticity sources at the cells' centres (peak 1, sigma a quarter of the
# spacing), amplitudes bounded by 5: the bound at which the local proportional law a_i = -k (omega(x_i) -
# omega_L(x_i)) laminarises every start. Point vorticity probes at the sources, an action every 0.1 time
# units. "Within" is d / (Re/n) < 0.01 (the RMS 0.1 of the evaluation) within T = 20 time units, held to 40.
# One local actor shared by every source reads the 3 x 3 probes around it and the setpoint; the apg stage
# trains it through the differentiable 2D closed loop (uses the model).
base: kolmogorov
name: K40_easy
stages: [apg]
env:
  action_bound: 5.0
  lattice_offset: 0.5
  action_cost: 0.0
network:
  actor_hidden: [16]
  actor_activations: [tanh]
apg:
  iterations: 100
  batch: 16
  horizon: 10.0
  lr: 3.0e-3
  objective: log_distance
  validate_every: 25
eval:
  t_end: 40.0
  success_within: 20.0
  validation_n: 16
