# A tiny distillation from nothing for tests: the teacher stage trains smoke's full-state actor (the
# base recipe smoke read with network.actor_key=state: DDPG of 400 frames), the distill stage
# imitates it from the sensors in two DAgger rounds with the state head, the apg stage fine-tunes the
# student. Every part of [teacher, distill, apg] in well under a minute.
base: smoke
name: smoke_distill
stages: [teacher, distill, apg]
distill:
  teacher: stage
  rounds: 2
  starts: 8
  steps: 20
  fit_updates: 50
  batch: 64
  max_pairs: 320
  state_head: 1.0
apg:
  iterations: 4
  batch: 4
  horizon: 2.0
  validate_every: 2
