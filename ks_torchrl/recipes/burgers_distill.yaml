# The reaction-Burgers problem (recipe burgers) by the distilled recipe from nothing: the teacher
# stage trains burgers' full-state actor (the base recipe read with network.actor_key=state: DDPG),
# the distill stage imitates it from the sensors (DAgger rounds with the state head), the apg stage
# fine-tunes the student through the closed loop (uses the model). The model-free result beside it
# is the recipe burgers. Figures: (docs/results.md, "A new system by the distilled recipe").
base: burgers
name: burgers_distill
stages: [teacher, distill, apg]
network:
  actor_hidden: [512, 512]
  actor_activations: [swish, tanh]
distill:
  teacher: stage
  rounds: 6
  starts: 256
  steps: 120
  beta: 0.5
  fit_updates: 2000
  batch: 512
  max_pairs: 184320
  state_head: 1.0
  reflect: 0.0                    # the mirror v(x) -> -v(-x) is the KS plant's symmetry
apg:
  iterations: 200
