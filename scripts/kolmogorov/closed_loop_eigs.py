"""The laminar state's leading eigenvalues under the local proportional law a_i = -k (y_i - y_i*) of a
lattice of sources with a probe at each (linearised, continuous time, dense at N = 32):
python scripts/kolmogorov/closed_loop_eigs.py [lattice width offset ...], e.g. 8 0.25 0.5 16 0.5 0"""
import sys

import numpy as np
import torch

from ks_torchrl.envs.kolmogorov import KolmogorovEnv

torch.set_num_threads(2)
N = 32
args = [float(a) for a in sys.argv[1:]] or [8, 0.25, 0.5]
for lat, width, offset in zip(args[::3], args[1::3], args[2::3]):
    lat = int(lat)
    env = KolmogorovEnv(grid=(N, N), initial=torch.zeros(N, N), include_state=False, actuator_lattice=(lat, lat),
                        sensor_lattice=(lat, lat), actuator_width=width, lattice_offset=offset)
    plant = env.plant
    J = plant.solver.jacobian(plant.target).numpy()              # d rhs_i / d omega_j over the flattened grid
    Phi = plant.actuators.shapes.reshape(lat * lat, -1).numpy()  # the sources (mean-free)
    S = plant.sensors.matrix.numpy()                             # readings = omega @ S
    row = [float(np.linalg.eigvals(J - k * Phi.T @ S.T).real.max()) for k in (0.0, 2.0, 8.0, 32.0)]
    print(f"{lat} x {lat}, sigma {width} of the spacing, offset {offset}: max Re(lambda) at k = 0, 2, 8, 32:",
          " ".join(f"{x:.3f}" for x in row))
