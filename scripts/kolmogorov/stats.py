"""Turbulence statistics at Re=40, n=4: python stats.py N B T_SPIN T_END SEED"""
import sys, time, math, json
import numpy as np, torch
torch.set_num_threads(1)

from ks_torchrl.solver import SpectralSolver
from ks_torchrl.solver.navier_stokes import KolmogorovFlow

N, B, T_SPIN, T_END, SEED = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5])
dt = 0.01
s = SpectralSolver(KolmogorovFlow(40.0, 4), L=(2*math.pi,)*2, N=(N, N), dt=dt, scheme="etdrk2")
pde, grid = s.pde, s.grid
EL, DL = pde.laminar_energy(), pde.laminar_dissipation()
gen = torch.Generator().manual_seed(SEED)
noise = torch.randn(B, N, N, dtype=torch.float64, generator=gen)
noise = noise - noise.mean((-1, -2), keepdim=True)
w = pde.laminar(grid) + 0.1 * noise
t0 = time.perf_counter()
every = 10   # sample every 0.1 time units
spin_E = []
n_spin = int(round(T_SPIN / dt)) // every
for i in range(n_spin):
    w = s.advance(w, every)
    if i % 100 == 99:
        spin_E.append((pde.energy(w, grid) / EL).tolist())
n_avg = int(round((T_END - T_SPIN) / dt)) // every
E, D, I = [], [], []
spec = torch.zeros(B, N // 2 + 1, dtype=torch.float64)
n_spec = 0
for i in range(n_avg):
    w = s.advance(w, every)
    E.append(pde.energy(w, grid) / EL); D.append(pde.dissipation(w, grid) / DL); I.append(pde.input_power(w, grid) / DL)
    if i % 10 == 9:
        spec += pde.enstrophy_spectrum(w, grid); n_spec += 1
wall = time.perf_counter() - t0
E, D, I = (torch.stack(a).numpy() for a in (E, D, I))   # (T, B)
spec = (spec / n_spec).numpy()
cut = int(math.floor(2 / 3 * (N // 2) - 1 + 1e-12))
mean_spec = spec.mean(0)
res = {"N": N, "B": B, "t_spin": T_SPIN, "t_end": T_END, "seed": SEED, "wall_s": wall,
       "E_at_spin_end_per_run": spin_E[-1] if spin_E else None,
       "spin_E_every_1": spin_E}
for name, a in (("E", E), ("D", D), ("I", I)):
    per_run = a.mean(0)
    res[name] = {"mean": float(per_run.mean()), "stderr": float(per_run.std(ddof=1) / math.sqrt(B)) if B > 1 else None,
                 "per_run": per_run.tolist(), "min": float(a.min()), "max": float(a.max())}
res["spectrum_mean"] = mean_spec.tolist()
res["cut_shell"] = cut
res["spectrum_cut_over_peak"] = float(mean_spec[cut] / mean_spec.max())
res["spectrum_last_over_peak"] = float(mean_spec[-1] / mean_spec.max())
res["spectrum_peak_shell"] = int(mean_spec.argmax())
np.savez(f"stats_N{N}_B{B}_T{int(T_END)}_s{SEED}.npz", E=E, D=D, I=I, spec=spec, w=w.numpy())
json.dump(res, open(f"stats_N{N}_B{B}_T{int(T_END)}_s{SEED}.json", "w"), indent=1)
print(json.dumps({k: v for k, v in res.items() if k not in ("spectrum_mean", "spin_E_every_1")}))
