# K40_easy's task on 32 x 32 modes (E/E_lam and D/D_lam within 1 % of 64 x 64, docs/physics.md): the plant
# where the local actor is trained (the pretrain recipe of K40_easy); the same lattice, probes and actor.
base: K40_easy
name: K40_easy_32
env:
  grid: [32, 32]
