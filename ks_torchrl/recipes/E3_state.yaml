# The full-state teacher of E3's distillation: the recipe E3_sensors with the actor reading the 64 grid
# values instead of the sensors (a full-knowledge actor). Shipped per seed as
# seeds/E3_state_<seed> (E3_state: the seed with the most validation successes).
# Figures: (docs/results.md, "Distillation of a full-state actor").
base: E3_sensors
name: E3_state
network:
  actor_key: state
