# E2 on the plant as the project first read the paper: sigma = 0.4 taken as the standard
# deviation of each actuator, with the prefactor (2 pi sigma)^(-1/2) kept (area 0.63, peak 0.63):
# the "std" normalisation (called "seed" before; so was this recipe, E2_seed).
# The default (E2, E2_sensors) reads sigma as the variance (unit area, 1.58x this area). Reported beside the
# default (docs/results.md, "The other reading of the actuators"). This is today's recipe of that target on the
# first plant; the policies shipped before the switch (E*_std.pt) were trained on this plant with the
# recipes of their time (plain DDPG: no mirrored samples, no APG fine-tuning).
base: E2_sensors
name: E2_std
env:
  actuator_normalisation: std
