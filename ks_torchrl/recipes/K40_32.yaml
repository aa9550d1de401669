# K40's task on 32 x 32 modes: the plant where K40's local actor is trained (its pretrain recipe).
base: K40
name: K40_32
env:
  grid: [32, 32]
