# The local policy of L88_E2, trained where it learns best: L = 22 with the paper's 4 actuators and
# 4 sensors (the recipe E2's plant), each agent reading its 4 nearest sensors over the 8-frame
# history and the target's readings there (network.local_setpoint: which part of E2 its actuator
# sits under), one actor shared by every actuator. Uses the model, as E2 does: the teacher stage
# trains E2's full-state teacher (E2_state) with the run's seed, DAgger distils it into the shared
# actor, and the apg stage fine-tunes it through the closed loop. L88_E2 runs it at L = 88 (its
# pretrain stage). Figures: (docs/results.md, "The paper's plant made long").
base: E2
name: L22_E2_local
network:
  actor: local
  local_window: 4
  local_setpoint: true
  actor_hidden: [256, 256]
  actor_activations: [swish, swish]
  critic_hidden: [128, 128]
  critic_activations: [swish, swish]
  center_actor: false
loss:
  n_steps: 1
exploration:
  param_noise: false
distill:
  state_head: 0.0                 # the local actor has no state head
