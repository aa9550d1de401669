# K40 on the longer box [0, 4 pi] x [0, 2 pi] (128 x 64 modes) with a 16 x 8 lattice of the same spacing:
# the plant a policy trained on K40 is carried to (evaluate checkpoint=K40 plant=K40_box2).
base: K40
name: K40_box2
env:
  box: [12.566370614359172, 6.283185307179586]
  grid: [128, 64]
  actuator_lattice: [16, 8]
  sensor_lattice: [16, 8]
