# K40's task on 32 x 32 modes, where K40's local actor is trained (its pretrain recipe): DAgger rounds on the
# proportional law (its amplitudes clipped at 3; the sensors only, model-free), then APG through the
# differentiable closed loop (uses the model), 30 % of its starts near the laminar state.
base: K40
name: K40_32
stages: [distill, apg]
env:
  grid: [32, 32]
apg:
  iterations: 120
eval:
  n: 16                           # the nested run's own check; the run's evaluation is on 64 x 64
