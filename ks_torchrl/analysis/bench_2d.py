"""Throughput of the solver in two dimensions (``ks-torchrl bench 2d``): Kolmogorov flow beside
exponax's ``KolmogorovFlowVorticity`` stepping the same discrete equation.

Each figure is the best of a few repeats of a timed loop after a warm-up
(:func:`~ks_torchrl.analysis.timing.best_rate`); the project's row and the peer's of one grid,
batch and dtype are measured one after the other, so that the machine's drift between the two
figures compared stays small. The table is :mod:`~ks_torchrl.analysis.bench`'s.
"""
from __future__ import annotations

import math

import torch

from ..solver import KolmogorovFlow, SpectralSolver
from . import peers
from .timing import best_rate

#: ``bench 2d``: the grids (N x N points on [0, 2 pi)^2), the batches and the dtypes.
KOLMOGOROV_SIZES = (32, 64, 128)
KOLMOGOROV_BATCHES = (1, 16, 64)
KOLMOGOROV_DTYPES = ("float64", "float32")


def kolmogorov_rows(sizes=KOLMOGOROV_SIZES, batches=KOLMOGOROV_BATCHES, dtypes=KOLMOGOROV_DTYPES,
                    n_steps: int = 20, Re: float = 40.0, n: int = 4, dt: float = 0.01, with_peers: bool = True,
                    min_time: float = 0.4) -> list[dict]:
    """Solver-steps per second (batch x steps / s) of Kolmogorov flow (Re = 40, forcing wavenumber
    4, no drag, the 2/3 rule) on ``N x N`` points of ``[0, 2 pi)^2``: the project's FFT solver
    (ETDRK2, ``dt = 0.01``, eager, ``n_steps`` steps a call) from a perturbed laminar state, and
    beside it, where exponax is importable (``pip install .[peers]``), its
    ``KolmogorovFlowVorticity`` stepper of the same equation and step under ``jax.jit``, ``vmap``
    over the batch and ``lax.scan`` over the steps. ``ratio`` is the project's rate over the
    peer's; ``peer`` is ``None`` (and the peer's columns too) where exponax is missing.
    """
    with_peers = with_peers and peers.available()
    rows = []
    for N in sizes:
        for dtype_name in dtypes:
            dtype = getattr(torch, dtype_name)
            pde = KolmogorovFlow(Re=Re, n=n)
            solver = SpectralSolver(pde, L=(2 * math.pi, 2 * math.pi), N=(N, N), dt=dt, scheme="etdrk2", dtype=dtype)
            for batch in batches:
                gen = torch.Generator().manual_seed(batch)
                w = pde.laminar(solver.grid) + torch.randn(batch, N, N, dtype=torch.float64, generator=gen).to(dtype)
                rate = best_rate(lambda: solver.advance(w, n_steps), batch * n_steps, min_time=min_time)
                row = {"N": N, "batch": batch, "dtype": dtype_name, "scheme": "etdrk2", "dt": dt,
                       "threads": torch.get_num_threads(), "steps_per_s": rate,
                       "peer": None, "peer_steps_per_s": None, "ratio": None}
                if with_peers:
                    (peer,) = peers.kolmogorov_rows((N,), (batch,), dtype_name, n_steps, Re=Re, n=n, dt=dt,
                                                    min_time=min_time)
                    row.update(peer=peers.PEER, peer_steps_per_s=peer["steps_per_s"],
                               ratio=rate / peer["steps_per_s"])
                rows.append(row)
    return rows


__all__ = ["KOLMOGOROV_BATCHES", "KOLMOGOROV_DTYPES", "KOLMOGOROV_SIZES", "kolmogorov_rows"]
