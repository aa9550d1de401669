"""3a: laminar residual per scheme; 3b: turbulent start vs exponax over 10 time units."""
import sys, time, math, json
import numpy as np, torch
torch.set_num_threads(1)
import os

from ks_torchrl.solver import SpectralSolver
from ks_torchrl.solver.navier_stokes import KolmogorovFlow
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import exponax

out = {}
print("## 3a laminar residual, Re=40 n=4, dt=0.01, float64: max|w_n - w_L| / max|w_L|")
for N in (32, 64):
    for scheme in ("etdrk2", "etdrk4", "sirk3"):
        s = SpectralSolver(KolmogorovFlow(40.0, 4), L=(2*math.pi,)*2, N=(N, N), dt=0.01, scheme=scheme)
        wl = s.pde.laminar(s.grid)
        sc = float(wl.abs().max())
        r_rhs = float(s.rhs(wl).abs().max()) / sc
        w1 = s.advance(wl, 1); w1000 = s.advance(wl, 1000)
        r1 = float((w1 - wl).abs().max()) / sc; r1000 = float((w1000 - wl).abs().max()) / sc
        l2 = float(torch.linalg.norm(w1000 - wl) / torch.linalg.norm(wl))
        print(f"N={N} {scheme}: rhs {r_rhs:.2e}  1 step {r1:.2e}  1000 steps {r1000:.2e} (rel L2 {l2:.2e})", flush=True)
        out[f"lam_{N}_{scheme}"] = (r_rhs, r1, r1000, l2)

print("## 3b turbulent start vs exponax, N=64 dt=0.01 etdrk2")
N = 64
s = SpectralSolver(KolmogorovFlow(40.0, 4), L=(2*math.pi,)*2, N=(N, N), dt=0.01, scheme="etdrk2")
pde, grid = s.pde, s.grid
gen = torch.Generator().manual_seed(7)
noise = torch.randn(N, N, dtype=torch.float64, generator=gen); noise -= noise.mean()
w = pde.laminar(grid) + 0.1 * noise
t_spin = 200
w = s.advance(w, t_spin * 100)
print(f"after spin-up to t={t_spin}: E/E_L = {float(pde.energy(w, grid)/pde.laminar_energy()):.4f}, D/D_L = {float(pde.dissipation(w, grid)/pde.laminar_dissipation()):.4f}")
stepper = exponax.stepper.KolmogorovFlowVorticity(2, 2*math.pi, N, 0.01, diffusivity=1/40, drag=0.0,
                                                  injection_mode=4, injection_scale=-1.0)
def run(u, steps):
    return jax.jit(lambda u: jax.lax.scan(lambda a, _: (stepper(a), None), u, None, length=steps)[0])(u)
u = jnp.asarray(-w.numpy().T[None])
ours = w
print("t   rel L2 diff (ours vs exponax)   rel L2 change since start")
rows = []
for k in range(1, 11):
    ours = s.advance(ours, 100)
    u = run(u, 100)
    theirs = -np.asarray(u)[0].T
    o = ours.numpy()
    d = np.linalg.norm(o - theirs) / np.linalg.norm(theirs)
    ch = np.linalg.norm(o - w.numpy()) / np.linalg.norm(w.numpy())
    rows.append((k, d, ch))
    print(f"{k:2d}  {d:.3e}  {ch:.3f}", flush=True)
# one-step and rhs-level agreement from the turbulent state
u0 = jnp.asarray(-w.numpy().T[None])
one = -np.asarray(stepper(u0))[0].T
d1 = np.linalg.norm(s.advance(w, 1).numpy() - one) / np.linalg.norm(one)
print(f"one step from the turbulent state: rel L2 diff {d1:.3e}")
json.dump({"laminar": out, "exponax": rows, "one_step": d1}, open("laminar_exponax.json", "w"), indent=1)
