# The KS200 task of Peitz et al. (2024) on this plant: L = 200 steered to v = 0 (E0) by 80 actuators
# (spacing 2.5; peak-one Gaussians of standard deviation 1.0, gain 7.5; amplitudes in [-1, 1]), one
# Gaussian-averaged sensor at each actuator, a decision every 0.1 time units; one agent per actuator
# reading its own sensor, one small actor (6 tanh units) shared by every actuator (recipe L22_local
# at L = 200). The grid: N = 256 (1.28 points per unit length; docs/training.md, the grid's check).
# Model-free (the ddpg stage); `L200` is this plant's model-based recipe.
base: L22_local
name: L200_ddpg
env:
  L: 200.0
  N: 256
  n_actuators: 80
  n_sensors: 80
  sensor_sigma: 1.0
  actuator_sigma: 1.0
collector:
  total_frames: 32000             # 4,525 updates: every start held (seed 0, 705 s beside a second run; docs/results.md)
