# The KS22 task of Peitz et al. (2024) on this plant: L = 22 steered to v = 0 (E0) by 8 actuators
# (spacing 2.75; peak-one Gaussians of standard deviation 1.43, gain 7.5; amplitudes in [-1, 1]),
# one Gaussian-averaged sensor at each actuator, a decision every 0.1 time units; one agent per
# actuator reading its own sensor, one small actor (6 tanh units) shared by every actuator, its
# reward the RMS distance over its own cell (theirs: the local mean of |v|). Model-free: the ddpg
# stage with the agents' keys. Deviations from their code: this solver's grid (N = 64), the
# recipes' log-distance reward and action cost, one-step targets.
base: base
name: L22_local
env:
  target: E0
  n_actuators: 8
  n_sensors: 8
  sensor_placement: actuators
  sensor_sigma: 1.43
  actuator_normalisation: peak
  actuator_sigma: 1.43
  actuator_gain: 7.5
  action_bound: 1.0
  control_interval: 2
  horizon: 500
  frame_stack: 1
loss:
  n_steps: 1
network:
  actor: local
  local_window: 1
  actor_hidden: [6]
  actor_activations: [tanh]
  critic_hidden: [64, 64]
  critic_activations: [swish, swish]
  center_actor: false
exploration:
  param_noise: false
