# K40_easy's plant (Kolmogorov flow at Re = 40, n = 4 on the 2 pi box, 64 x 64 modes, an action every 0.1 time
# units) under HydroGym's actuation (hydrogym/jax/envs/kolmogorov.py): 4 global shear modes, the body forces
# a_m sin(m y) e_x at m = 4, 5, 6, 7 applied as their curl (ks_torchrl/solver/shear.py), amplitudes bounded by
# 0.5, read by |u| at the 8 x 8 probes from x = y = 0 (HydroGym's grid points [::8, ::8]). Our target and
# objective: the laminar state, log distance. Global actuators: one dense actor over the 64 probes, zero at
# the laminar state's readings; the apg stage trains it through the differentiable 2D closed loop. The modes
# depend on y alone and the laminar state's unstable modes have k_x != 0: no law can hold the laminar state
# (`ks-torchrl feedback law=lqr recipe=K40_shear`: not stabilisable); 30 apg iterations leave d at 6.8.
base: K40_easy
name: K40_shear
stages: [apg]
env:
  actuation: shear
  shear_modes: [4, 5, 6, 7]
  action_bound: 0.5
  sensor_kind: speed
  sensor_lattice: [8, 8]
  sensor_offset: 0.0
network:
  actor: dense
  local_setpoint: false
  center_actor: true
  actor_hidden: [32]
  actor_activations: [tanh]
