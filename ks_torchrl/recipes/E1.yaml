base: base
name: E1
env:
  target: E1
# DDPG, then its final actor fine-tuned through the differentiable closed loop (APG)
stages: [ddpg, apg]
apg:
  # the minimum-time surrogate over 30 time units: E1 takes longer than 20
  horizon: 30.0
