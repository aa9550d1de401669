# Kolmogorov flow at Re = 40, n = 4 on the 2 pi box (64 x 64 modes), turbulent, steered to its laminar state
# by the 8 x 8 lattice of Gaussian vorticity sources at the cells' centres (peak 1, sigma a quarter of the
# spacing), amplitudes bounded by 5: the bound at which the local proportional law a_i = -k (omega(x_i) -
# omega_L(x_i)) laminarises the starts (k = 8, tuned on the validation bank). Point vorticity probes at the
# sources, an action every 0.1 time units. "Within" is d / (Re/n) < 0.01 (the RMS 0.1 of the evaluation)
# within T = 20 time units, held to t = 40. One local actor shared by every source reads the 3 x 3 probes
# around it and the setpoint, centred (exactly zero at the laminar state). The pretrain stage trains it on
# the 32 x 32 plant (K40_easy_32: DAgger on the proportional law, model-free, then APG through the
# differentiable closed loop, which uses the model); its weights then run on this 64 x 64 plant.
base: kolmogorov
name: K40_easy
stages: [pretrain]
pretrain:
  recipe: K40_easy_32
env:
  action_bound: 5.0
  lattice_offset: 0.5
  action_cost: 0.0
  near_target_fraction: 0.3       # the apg stage's starts: 30 % the laminar state plus smooth noise of RMS 1.5
  near_target_rms: 1.5
network:
  actor_hidden: [16]
  actor_activations: [tanh]
  center_actor: true
distill:
  teacher: proportional           # a_i = -8 (y_i - y_i*), the sensors only
  proportional_gain: 8.0
  reflect: 0.0
  rounds: 3
  starts: 32
  steps: 120
  fit_updates: 1500
  batch: 256
apg:
  iterations: 60
  batch: 16
  horizon: 12.0
  lr: 3.0e-3
  objective: log_distance
  validate_every: 20
eval:
  t_end: 40.0
  success_within: 20.0
  validation_n: 16
