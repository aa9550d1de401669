# The full-state teacher of E1's distillation: the recipe E1_sensors with the actor reading the
# 64 grid values instead of the sensors (a full-knowledge actor). Shipped per seed as
# seeds/E1_state_<seed> (E1_state: the seed with the most validation successes).
# Figures: (docs/results.md, "What limits E1: the full-state diagnostic").
base: E1_sensors
name: E1_state
network:
  actor_key: state
