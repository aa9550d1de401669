# E3 from the sensors without a teacher: DDPG with mirrored samples, then its final actor
# fine-tuned through the differentiable closed loop (APG). The ddpg stage alone is the model-free
# result. The recipe of E3 before the distillation (E3), and the base of the full-state teacher
# (E3_state) and of the other E3 variants. Figures: (docs/results.md, "The default recipes on 128 starts").
base: base
name: E3_sensors
env:
  target: E3
  # measured: with 0.5 (the base) 11/15 starts reach E3 and 0/15 within 20 time units;
  # with 0.1, 15/15 reach it and 1/15 within 20 (docs/history.md, "The recipes on 15 starts")
  action_cost: 0.1
buffer:
  # half of every replay sample mirrored by the plant's symmetry v(x) -> -v(-x)
  # (ReflectionAugmentation); measured on 128 evaluation starts, variance plant (docs/history.md,
  # "The first 128-start runs"): seeds 0, 1, 2 without it 63, 55, 68 within 20, with it
  # 81, 80, 73; then the APG fine-tuning below: 99, 94, 95
  reflect: 0.5
# DDPG, then its final actor fine-tuned through the differentiable closed loop (APG, minimum-time
# surrogate over 25 time units, 1000 iterations)
stages: [ddpg, apg]
apg:
  horizon: 25.0
  iterations: 1000
