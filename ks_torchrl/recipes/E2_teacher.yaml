# The labelling stage of E2's distillation (uses the model): DAgger rounds of the full-state MPC
# teacher (horizon 20, 400 first iterations then 5 a control step, soft_time) along the sensor
# student's own trajectories, from 64 training-bank starts x 80 control steps a round; writes
# labels.pt into the run folder. Cost: (docs/results.md, "Distillation of the MPC").
base: E2_sensors
name: E2_teacher
stages: [distill]
distill:
  rounds: 5
  starts: 64
  steps: 80
