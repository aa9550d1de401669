# The full-state teacher of E2's distillation: the recipe E2_sensors with the actor reading the 64 grid
# values instead of the sensors (a full-knowledge actor). Shipped per seed as
# seeds/E2_state_<seed> (E2_state: the seed with the most validation successes).
# Figures: (docs/results.md, "Distillation of a full-state actor").
base: E2_sensors
name: E2_state
network:
  actor_key: state
