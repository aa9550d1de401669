# The paper's plant made long: L = 88 (four periods of E1's L = 22), 16 actuators and 16 sensors
# placed as the paper places 4 in each 22 units (sigma 0.4 read as the variance, amplitudes in
# [-0.5, 0.5], a decision every 0.25 time units), steered to E2 tiled four times. The grid keeps
# the paper's 64 points per 22 units (N = 256). The actor is L22_E2_local's: one agent per actuator
# reading its 4 nearest sensors over the 8-frame history and the target's readings there, one
# actor shared by every actuator. The pretrain stage trains it at L = 22 (the recipe L22_E2_local:
# teacher, distillation and apg there; it uses the model), then the apg stage fine-tunes the same
# weights here through the L = 88 closed loop (600 iterations of 32 starts over 20 time units, the
# minimum-time surrogate, learning rate 1e-3; it uses the model). Figures: (docs/results.md, "The paper's plant made long").
base: L22_E2_local
name: L88_E2
stages: [pretrain, apg]
pretrain:
  recipe: L22_E2_local
apg:
  iterations: 600
  lr: 1.0e-3
  batch: 32
  horizon: 20.0
env:
  L: 88.0
  N: 256
  n_actuators: 16
  n_sensors: 16
  solver_gradient: autograd       # the gradient through the FFT steps (the L200 recipe's choice)
