name: distill
base: base
seed: 0
threads: 0
compile: false
cudagraphs: false
checkpoint_every: 200
run_dir: RUN_DIR
resume: ''
recipe: smoke
overrides:
- run_dir=RUN_DIR
- logger.backend=none
- loss.algorithm=distill
- distill.rounds=2
- distill.starts=2
- distill.steps=3
- distill.fit_updates=4
- distill.mpc_horizon=0.5
- distill.mpc_first_iters=2
- distill.mpc_iters=1
- eval.n=2
- name=distill
env:
  system: ks
  target: E2
  num_envs: 4
  control_interval: 5
  horizon: 20
  reward: log_distance
  reward_scale: 0.1
  action_cost: 0.5
  distance_cost: 0.0
  divergence_threshold: 10.0
  divergence_penalty: -100.0
  actuator_normalisation: variance
  action_bound: 0.5
  near_target_fraction: 0.3
  near_target_rms: 0.1
  scheme: sirk3
  solver_backend: fft
  compile_solver: false
  compile_gradient: false
  dtype: float64
  device: cpu
  sensor_noise: 0.0
  observation_delay: 0
  frame_stack: 8
network:
  actor_hidden:
  - 16
  - 16
  actor_activations:
  - swish
  - tanh
  critic_hidden:
  - 32
  - 32
  critic_activations:
  - swish
  - swish
  critic_keys:
  - observation
  - state
  center_actor: true
  actor_key: observation
loss:
  algorithm: distill
  gamma: 0.99
  n_steps: 5
  tau: 0.005
  loss_function: l2
  td3_policy_noise: 0.1
  td3_noise_clip: 0.25
  td3_actor_every: 2
optim:
  actor_lr: 0.001
  critic_lr: 0.001
  batch_size: 32
  updates_per_batch: 4
  grad_clip: 10.0
  weight_decay: 0.0
apg:
  iterations: 500
  batch: 64
  horizon: 20.0
  lr: 0.0003
  validate_every: 50
  init: ''
  objective: soft_time
  finetune: false
  tau: 0.25
shac:
  iterations: 500
  warmup: 100
  batch: 64
  horizon: 10.0
  gamma: 0.99
  lmbda: 0.95
  actor_lr: 0.0003
  value_lr: 0.001
  value_updates: 16
  value_batch: 256
  target_alpha: 0.2
  grad_clip: 1.0
  reward: env
  validate_every: 50
  init: ''
  finetune: false
distill:
  labels: ''
  rounds: 2
  starts: 2
  steps: 3
  beta: 0.5
  fit_updates: 4
  batch: 256
  lr: 0.001
  weight_decay: 0.0
  reflect: 0.5
  max_pairs: 200000
  mpc_horizon: 0.5
  mpc_iters: 1
  mpc_first_iters: 2
  mpc_lr: 0.05
  mpc_objective: soft_time
exploration:
  param_noise: true
  param_init_std: 0.05
  param_target_std: 0.2
  param_target_std_end: 0.02
  param_anneal_batches: 10
  param_adapt_factor: 1.05
  param_resample_every: 50
  ou_sigma: 0.1
  ou_theta: 0.15
  ou_sigma_end: 0.05
  ou_anneal_frames: 400
buffer:
  size: 10000
  prioritized: true
  alpha: 0.6
  beta: 0.4
  reflect: 0.0
collector:
  frames_per_batch: 40
  total_frames: 400
  init_random_frames: 80
  num_workers: 0
  backend: process
  start_method: spawn
  ray_init: {}
  ray_cpus_per_worker: 1.0
  stall_factor: 20.0
  stall_floor_s: 60.0
logger:
  backend: none
  wandb_mode: offline
  project: ks_torchrl
  log_every: 1
  progress_every_s: 30.0
eval:
  'n': 2
  t_end: 5.0
  success_distance: 0.1
  success_within: 20.0
  every_frames: 32000
  validation_n: 16
