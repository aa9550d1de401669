# E1 from the sensors, distilled from a full-state teacher (uses the model: the teacher reads the
# simulated state, the apg stage differentiates the solver). The teacher stage trains the
# full-state DDPG + APG actor first, with the run's seed and plant (recipe E1_state over 192,000 DDPG
# frames, in <run>/teacher/; distill.teacher=<a policy file> skips it: the shipped seeds/E1_state_<seed>
# are this teacher stage's, trained from nothing);
# DAgger rounds on the student's own closed loops label every visited state with the teacher's action; then the apg stage fine-tunes the student through the closed loop. The student reads the
# 8-frame window; network.memory=gru makes it recurrent (a GRU memory beside the window, fitted along
# whole trajectories: more validation successes, twice the training time). The model-free result
# beside it is E1_sensors' ddpg stage.
# Figures: (docs/results.md, "Distillation of a full-state actor").
base: E1_sensors
name: E1
stages: [teacher, distill, apg]
teacher:
  recipe: E1_state                # its full-state teacher, trained first with the run's seed and plant
  overrides: [collector.total_frames=192000]   # E1_state: 320000 (the time from nothing)
network:
  actor_hidden: [512, 512]
  actor_activations: [swish, tanh]
distill:
  teacher: stage                  # the teacher stage's actor (distill.teacher=seeds/E1_state_<s>: the shipped one)
  rounds: 10
  starts: 512
  steps: 120
  beta: 0.5
  fit_updates: 2000              # per round (4000 before; 1500 measured: a higher p90, docs/results.md)
  batch: 512
  max_pairs: 614400
  state_head: 1.0                 # the auxiliary head that predicts the visited state (StateHead), weight 1
apg:
  iterations: 500                 # the student's fine-tuning (250 before: ratio 1.22 / 1.57 over five seeds, now 1.18 / 1.48)
