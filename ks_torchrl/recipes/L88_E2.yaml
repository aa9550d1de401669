# The paper's plant made long: L = 88 (four periods of E1's L = 22), 16 actuators and 16 sensors
# placed as the paper places 4 in each 22 units (sigma 0.4 read as the variance, amplitudes in
# [-0.5, 0.5], a decision every 0.25 time units), steered to E2 tiled four times; one agent per
# actuator reading its 4 nearest sensors over the 8-frame history, one actor shared by every
# actuator. The grid keeps the paper's 64 points per 22 units (N = 256).
base: base
name: L88_E2
env:
  target: E2
  L: 88.0
  N: 256
  n_actuators: 16
  n_sensors: 16
loss:
  n_steps: 1
network:
  actor: local
  local_window: 4
  actor_hidden: [64, 64]
  actor_activations: [swish, swish]
  critic_hidden: [128, 128]
  critic_activations: [swish, swish]
  center_actor: false
exploration:
  param_noise: false
