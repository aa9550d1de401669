"""The local proportional law a_i = -k (y_i - y_i*) on the 64 x 64 plant of recipes/kolmogorov.yaml (8 x 8
sources and probes), from 8 turbulent starts of the evaluation bank or from the laminar state plus a smooth
perturbation of RMS `start` of Re/n: python scripts/kolmogorov/proportional_law.py BOUND K [START]"""
import sys

import torch

from ks_torchrl.envs.kolmogorov import KolmogorovEnv, TurbulentStates

torch.set_num_threads(1)
bound, k = float(sys.argv[1]), float(sys.argv[2])
start = float(sys.argv[3]) if len(sys.argv) > 3 else None
env = KolmogorovEnv(action_bound=bound, batch_size=[8], initial=TurbulentStates(seed=1), include_state=False)
plant, grid = env.plant, env.plant.solver.grid
if start is None:
    v = env.initial.sample(8, torch.Generator().manual_seed(0)).reshape(8, *grid.shape)
else:
    noise = torch.randn(8, *grid.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    noise = grid.ifft(grid.fft(noise) * (grid.wavenumber_norm <= 4))
    v = plant.target + start * env.distance_scale / 2**0.5 * noise / noise.pow(2).mean((-2, -1), keepdim=True).sqrt()
target = plant.observe(plant.target[None])[0]
for step in range(1, 301):
    v = plant.step(v, (-k * (plant.observe(v) - target)).clamp(-bound, bound))
    if step % 50 == 0:
        print(f"t = {step * plant.control_dt:g}: distance / (Re/n)",
              " ".join(f"{d:.3g}" for d in (plant.distance(v)[:, 0] / env.distance_scale).tolist()), flush=True)
