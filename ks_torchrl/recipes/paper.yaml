# The paper's settings as written, for the record: sensors-only critic, no observation history,
# reward -d with no action cost, one-step TD targets, every episode from the attractor. Target by override: env.target=E1|E2|E3.
base: base
name: paper
env:
  reward: distance
  reward_scale: 1.0
  action_cost: 0.0
  near_target_fraction: 0.0
  frame_stack: 1
loss:
  n_steps: 1
network:
  critic_keys: [observation]
  center_actor: false
optim:
  updates_per_batch: 40   # the update budget of the runs reported for this recipe
eval:
  every_frames: 8000
