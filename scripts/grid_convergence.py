"""The grid a domain needs: the attractor's energy spectrum and the leading Lyapunov exponent at N
and 2N (docs/training.md, "The plant's size and layout").
Usage: python scripts/grid_convergence.py L N [N ...] [--runs R] [--t-end T]"""
import json
import sys

import torch

from ks_torchrl.plant.initial import AttractorBank
from ks_torchrl.solver import ks_solver
from ks_torchrl.solver.lyapunov import lyapunov_exponents

torch.set_num_threads(1)
args = sys.argv[1:]
runs = int(args[args.index("--runs") + 1]) if "--runs" in args else 4
t_end = float(args[args.index("--t-end") + 1]) if "--t-end" in args else 600.0
args = [a for i, a in enumerate(args) if not (a.startswith("--") or (i and args[i - 1].startswith("--")))]
L, grids = float(args[0]), [int(n) for n in args[1:]]
rows = []
for N in grids:
    bank = AttractorBank(L=L, N=N, seed=1).bank                 # 960 attractor states (32 runs)
    spectrum = (torch.fft.rfft(bank, dim=-1).abs() / N).pow(2).mean(0)   # mean |v_k|^2 per mode k
    lyap = lyapunov_exponents(ks_solver(L=L, N=N), n_exponents=1, t_end=t_end, n_trajectories=runs)
    rows.append({"L": L, "N": N, "energy": float(0.5 * bank.pow(2).mean()), "lambda1": lyap["exponents"][0],
                 "lambda1_stderr": lyap["stderr"][0], "spectrum": spectrum.tolist(), "wall_s": lyap["wall_s"]})
    print(json.dumps({k: v for k, v in rows[-1].items() if k != "spectrum"}), flush=True)
# the spectrum in bands of width 0.25 in wavenumber (one mode's mean over the bank is too noisy),
# up to the band where it falls below 1e-6 of its peak, compared between consecutive grids
for a, b in zip(rows, rows[1:]):
    n = len(a["spectrum"]) - 1
    q = torch.arange(n + 1) * 2 * torch.pi / L
    band = (q / 0.25).long()
    sa = torch.zeros(int(band.max()) + 1).index_add_(0, band, torch.tensor(a["spectrum"]))
    sb = torch.zeros(int(band.max()) + 1).index_add_(0, band, torch.tensor(b["spectrum"][: n + 1]))
    keep = sb > 1e-6 * sb.max()
    keep[0] = False   # the mean mode: zero
    rel = ((sa - sb).abs() / sb)[keep]
    print(json.dumps({"N": a["N"], "vs": b["N"], "energy_rel": abs(a["energy"] / b["energy"] - 1),
                      "lambda1_rel": abs(a["lambda1"] / b["lambda1"] - 1), "bands": int(keep.sum()),
                      "q_max_compared": float(0.25 * (keep.nonzero().max() + 1)),
                      "band_rel_max": float(rel.max()), "band_rel_median": float(rel.median())}), flush=True)
