# E1 with each actuator normalised to a peak of 1 (as codes derived from the paper do) instead of
# the paper's formula (2 pi sigma)^-1/2 exp(-(x - x_i)^2 / 2 sigma^2), whose peak is 0.63: 1.58x the
# forcing per unit amplitude, same bound 0.5. Not the paper's plant. Why it exists: open-loop
# optimal control (`ks-torchrl optimal target=E1`) reaches E1 within 20 time units from 0 of the
# 15 evaluation starts with the paper's actuators and from 11 of 15 with these (docs/history.md,
# "The choice of plant").
base: E1_sensors
name: E1_peak
env:
  actuator_normalisation: peak
