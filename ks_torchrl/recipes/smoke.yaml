# A tiny run for tests: every part of the pipeline in a few seconds.
base: base
name: smoke
compile: false        # compilation takes longer than the whole smoke run
env:
  target: E2
  num_envs: 4
  horizon: 20
  compile_gradient: false   # its APG runs are shorter than the compilation
network:
  actor_hidden: [16, 16]
  critic_hidden: [32, 32]
collector:
  frames_per_batch: 40
  total_frames: 400
  init_random_frames: 80
optim:
  batch_size: 32
  updates_per_batch: 4
buffer:
  size: 10000
exploration:
  param_anneal_batches: 10
  ou_anneal_frames: 400
checkpoint_every: 200
logger:
  backend: csv
eval:
  n: 3
  t_end: 5.0
