# E1 from the sensors without a teacher: DDPG, then its final actor fine-tuned through the
# differentiable closed loop (APG). The ddpg stage alone is the model-free result. The recipe of
# E1 before the distillation (E1), and the base of the full-state teacher (E1_state) and of the
# other E1 variants. Figures: (docs/results.md, "The default recipes on 128 starts").
base: base
name: E1_sensors
env:
  target: E1
stages: [ddpg, apg]
apg:
  # the minimum-time surrogate over 30 time units: E1 takes longer than 20
  horizon: 30.0
