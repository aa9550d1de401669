# Shared base of the target recipes E1, E2, E3. Every key is checked against ks_torchrl/pipeline/schema.py.
# Deviations from the paper's stated settings, each measured (docs/results.md, "Deviations from the paper"):
#   - the critic sees the full state besides the sensors (asymmetric actor-critic); the actor,
#     i.e. the controller, still sees only the 4 sensors;
#   - the actor and the critic see the last 8 sensor readings (CatFrames, 2 time units), not only the last;
#   - reward -0.1 [log(d + 0.01) + 0.5 |a|^2] instead of -d: steep near the target, and
#     actuation is not free;
#   - 30 % of training episodes start near the target (smooth perturbation of RMS 0.1);
#   - the actor is centred: exactly zero at the target's observation, so the target is an
#     exact equilibrium of the closed loop (measured: final distance 1e-7 instead of 0.02-0.08);
#   - 5-step returns (loss.n_steps) instead of one-step TD targets (measured, E3: 4/15 instead
#     of 1/15, median time 26 instead of 35 with the 8-frame history).
# Speed (docs/history.md, "Training speed"; measured on 128 evaluation starts): the loss is compiled, and 25
# updates per batch of 160 frames (49.5k updates over the run, was 40 and 79k) with validation
# every 32k frames (was 8k) train E2 to the same within-20 share in under half the time.
name: base
seed: 0
compile: true
env:
  # the paper's words: sigma = 0.4 is the variance of each unit-area Gaussian actuator (docs/physics.md,
  # "The environment"); the reading of sigma as a standard deviation (std) is the E*_std recipes
  actuator_normalisation: variance
  num_envs: 16
  control_interval: 5
  horizon: 200
  reward: log_distance
  reward_scale: 0.1
  near_target_fraction: 0.3
  near_target_rms: 0.1
  action_cost: 0.5
  frame_stack: 8
loss:
  n_steps: 5
network:
  critic_keys: [observation, state]
  center_actor: true
collector:
  frames_per_batch: 160
  total_frames: 320000
  init_random_frames: 3200
optim:
  batch_size: 200
  updates_per_batch: 25
apg:
  # the apg stage's settings (stages: [ddpg, apg] in E1_sensors and E3_sensors, [distill, apg] in E1, E2, E3): the
  # minimum-time surrogate over the horizon, from 64 training-bank starts per iteration
  objective: soft_time
  iterations: 500
  batch: 64
  lr: 3.0e-4
  validate_every: 50
eval:
  every_frames: 32000
  validation_n: 16
