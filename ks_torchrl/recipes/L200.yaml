# L200_ddpg's task (the KS200 plant of Peitz et al. 2024: L = 200 to v = 0, 80 actuators, one
# Gaussian-averaged sensor at each) by the apg stage: it uses the model. Each agent reads the window of
# its 5 nearest sensors (its own and two on each side; theirs: its own only; 3 and 1 measured slower,
# docs/results.md), one actor of 16 tanh units shared by every actuator, trained from scratch through
# the differentiable closed loop on the minimum-time surrogate over 3 time units (the gradient by
# autograd through the FFT steps, N = 256), no action cost (the task is the time to v = 0; the
# amplitudes are bounded). The model-free result beside it: L200_ddpg.
base: L200_ddpg
name: L200
stages: [apg]
env:
  solver_gradient: autograd
  action_cost: 0.0
network:
  local_window: 5
  actor_hidden: [16]
apg:
  iterations: 400
  batch: 16
  horizon: 3.0
  lr: 3.0e-3
