# E2 from the sensors without a teacher: DDPG alone (model-free), the recipe of E2 before its
# distillation (E2), and the base of the full-state teacher (E2_state) and of the other E2
# variants. Figures: (docs/results.md, "The default recipes on 128 starts").
base: base
name: E2_sensors
env:
  target: E2
