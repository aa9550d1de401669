# K40_easy's task on 32 x 32 modes (E/E_lam and D/D_lam within 1 % of 64 x 64, docs/physics.md), where
# K40_easy's local actor is trained (its pretrain recipe): DAgger rounds on the proportional law (the
# sensors only, model-free), then APG through the differentiable closed loop (uses the model).
base: K40_easy
name: K40_easy_32
stages: [distill, apg]
env:
  grid: [32, 32]
eval:
  n: 16                           # the nested run's own check; the run's evaluation is on 64 x 64
