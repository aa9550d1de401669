import sys, time, math, json
import numpy as np, torch
torch.set_num_threads(1)

from ks_torchrl.solver import SpectralSolver
from ks_torchrl.solver.navier_stokes import KolmogorovFlow
from ks_torchrl.solver.newton import leading_eigenvalues

def solver(Re, N, n=4):
    return SpectralSolver(KolmogorovFlow(Re=Re, n=n), L=(2*math.pi, 2*math.pi), N=(N, N), dt=0.01, scheme="etdrk2")

def lead(Re, N, k=6, method=None):
    s = solver(Re, N)
    w = s.pde.laminar(s.grid)
    return leading_eigenvalues(s, w, k=k, method=method)

mode = sys.argv[1]
if mode == "top":
    for N in (32, 64):
        t = time.perf_counter(); e = lead(40.0, N, k=8); dt = time.perf_counter() - t
        print(f"N={N} arnoldi ({dt:.1f}s):", np.array2string(e, precision=10))
    t = time.perf_counter(); e = lead(40.0, 32, k=8, method="dense"); dt = time.perf_counter() - t
    print(f"N=32 dense ({dt:.1f}s):", np.array2string(e, precision=10))
elif mode == "crit":
    for N in (32, 64):
        lo, hi = 2.0, 40.0
        flo, fhi = lead(lo, N, 2)[0].real, lead(hi, N, 2)[0].real
        print(N, "Re", lo, flo, "Re", hi, fhi)
        while hi - lo > 1e-7:
            mid = 0.5 * (lo + hi)
            f = lead(mid, N, 2)[0].real
            if f > 0: hi = mid
            else: lo = mid
        print(f"N={N} Re_c in [{lo:.8f}, {hi:.8f}]", lead(lo, N, 2), lead(hi, N, 2))
if mode == "brent":
    from scipy.optimize import brentq
    out = {}
    for N in [int(a) for a in sys.argv[2:]]:
        calls = []
        def f(Re):
            e = lead(Re, N, 4)
            calls.append((Re, e[0].real))
            return e[0].real
        t = time.perf_counter()
        for lo in (2.0, 5.0, 8.0):
            print(N, "f(%g)=" % lo, f(lo))
        rc = brentq(f, 8.0, 40.0, xtol=1e-10, rtol=1e-12)
        e = lead(rc, N, 6)
        print(f"N={N}: Re_c = {rc:.10f} ({len(calls)} evals, {time.perf_counter()-t:.0f}s); eig at Re_c:", np.array2string(e, precision=8))
        out[N] = rc
    print(json.dumps(out))
