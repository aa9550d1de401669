# A tiny run of the local policy for tests: one agent per actuator (8 on L = 44, E0), one small
# actor and one critic shared by every agent, the ddpg stage with the agents' keys.
base: smoke
name: smoke_local
env:
  target: E0
  L: 44.0
  N: 128
  n_actuators: 8
  n_sensors: 8
  frame_stack: 2
loss:
  n_steps: 1
network:
  actor: local
  local_window: 2
  actor_hidden: [6]
  actor_activations: [tanh]
  critic_hidden: [32, 32]
  critic_activations: [swish, swish]
  center_actor: false
exploration:
  param_noise: false
