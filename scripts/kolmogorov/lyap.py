"""lambda_1..m at Re=40 n=4: python lyap.py N B M T_END SEED"""
import sys, time, math, json
import numpy as np, torch
torch.set_num_threads(1)

from ks_torchrl.solver import SpectralSolver
from ks_torchrl.solver.navier_stokes import KolmogorovFlow
from ks_torchrl.solver.lyapunov import lyapunov_exponents
N, B, M, T_END, SEED = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5])
s = SpectralSolver(KolmogorovFlow(40.0, 4), L=(2*math.pi,)*2, N=(N, N), dt=0.01, scheme="etdrk2")
gen = torch.Generator().manual_seed(100 + SEED)
noise = torch.randn(B, N, N, dtype=torch.float64, generator=gen); noise -= noise.mean((-1, -2), keepdim=True)
v0 = s.pde.laminar(s.grid) + 0.1 * noise
r = lyapunov_exponents(s, n_exponents=M, t_end=T_END, n_trajectories=B, t_transient=100.0,
                       t_tangent_transient=20.0, qr_interval=1.0, seed=SEED, v0=v0)
r["N"] = N; r["M"] = M; r["E_over_EL"] = r["mean_energy"] / s.pde.laminar_energy()
print(json.dumps(r))
json.dump(r, open(f"lyap_N{N}_B{B}_M{M}_T{int(T_END)}_s{SEED}.json", "w"), indent=1)
