# The reaction-Burgers problem (ks_torchrl/envs/burgers.py): hold v = 0 against a growing mode 1
# and its saturated shock, with the pipeline and settings of the KS recipes.
base: base
name: burgers
env:
  system: burgers
  target: E0
collector:
  total_frames: 160000
