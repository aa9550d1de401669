# E3 from the sensors, distilled from a full-state teacher (uses the model: the teacher reads the
# simulated state, the apg stage differentiates the solver). The teacher stage trains the
# full-state DDPG + APG actor first, with the run's seed and plant (recipe E3_state, in <run>/teacher/;
# shipped for seeds 0-4 as seeds/E3_state_<seed>: distill.teacher=seeds/E3_state_<seed> skips it);
# DAgger rounds on the student's own closed loops label every visited state with the teacher's action; then the apg stage (E3's: 25 time units, 400 iterations) fine-tunes the student through
# the closed loop. The model-free result beside it is E3_sensors' ddpg stage.
# Figures: (docs/results.md, "Distillation of a full-state actor").
base: E3_sensors
name: E3
stages: [teacher, distill, apg]
teacher:
  recipe: E3_state                # its full-state teacher, trained first with the run's seed and plant
  overrides: [collector.total_frames=192000, apg.iterations=500]   # E3_state: 320000, 1000 (the time from nothing)
network:
  actor_hidden: [512, 512]
  actor_activations: [swish, tanh]
distill:
  teacher: stage                  # the teacher stage's actor (distill.teacher=seeds/E3_state_<s>: the shipped one)
  rounds: 10
  starts: 512
  steps: 120
  beta: 0.5
  fit_updates: 2000              # per round (4000 before; 1500 measured: a higher p90, docs/results.md)
  batch: 512
  max_pairs: 614400
  state_head: 1.0                 # the auxiliary head that predicts the visited state (StateHead), weight 1
apg:
  iterations: 400                 # the student's fine-tuning (500 before: 67 s more; ratio 1.03 / 1.45 against 1.04 / 1.47)
