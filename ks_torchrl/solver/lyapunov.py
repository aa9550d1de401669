r"""Leading Lyapunov exponents by tangent evolution with QR re-orthonormalisation.

The tangent map over one re-orthonormalisation interval is applied either exactly, with
forward-mode automatic differentiation (``tangent="jvp"``: :func:`torch.func.jvp` of
:meth:`SpectralSolver.advance`), or by central differences of nearby trajectories
(``tangent="central"``, default: :math:`[\phi(v + \epsilon q) - \phi(v - \epsilon q)] / 2\epsilon`
with :math:`\epsilon = 10^{-6}`, an :math:`O(\epsilon^2)` error far below the statistical one,
and about ten times faster on the CPU because the batch runs without dual tensors).
``m`` zero-mean tangent vectors (the mean is conserved and neutral; it is excluded) are
advanced for ``qr_every`` steps, re-orthonormalised by QR (Benettin et al. 1980; Shimada &
Nagashima 1979), and :math:`\lambda_i = \frac{1}{T}\sum \log |R_{ii}|`. Several independent
trajectories run side by side in one batch and their estimates are averaged; their spread
gives the standard error reported.

On a box (a 2D grid) the states and tangent vectors have the grid's shape ``(N_y, N_x)`` and
are flattened for the QR; ``v0`` gives the starting states (e.g. a perturbed laminar flow) and
``mean_energy`` is the PDE's own energy where it defines one (the kinetic energy of a flow).
"""
from __future__ import annotations

import time

import torch
from torch.func import jvp

from .solver import SpectralSolver


def lyapunov_exponents(solver: SpectralSolver, n_exponents: int = 4, t_end: float = 1000.0,
                       n_trajectories: int = 8, t_transient: float = 100.0,
                       qr_interval: float = 1.0, seed: int = 0, tangent: str = "central",
                       epsilon: float = 1e-6, v0: torch.Tensor | None = None,
                       t_tangent_transient: float = 0.0) -> dict:
    r"""Leading ``n_exponents`` Lyapunov exponents, averaged over ``n_trajectories`` runs of ``t_end``.

    Returns ``{"exponents", "stderr", "t_end", "n_trajectories", "mean_energy", "wall_s"}``;
    ``mean_energy`` is the time- and ensemble-average of :math:`\\frac1L\\int v^2/2` over the
    same runs (on a box: the PDE's ``energy(v, grid)`` where it has one).

    ``v0`` ``(n_trajectories, *grid.shape)``: the states the transient starts from (default: white
    noise of amplitude 0.1, mean removed). ``t_tangent_transient``: a time over which the tangent
    vectors are advanced and re-orthonormalised before :math:`\log|R_{ii}|` is summed (they align
    with the leading directions first; the trajectory keeps moving, so ``t_end`` is measured after it).
    """
    grid = solver.grid
    if n_exponents < 1 or n_exponents >= grid.n_points:
        raise ValueError(f"n_exponents must be in [1, {grid.n_points - 1}], got {n_exponents}")
    if tangent not in ("central", "jvp"):
        raise ValueError(f"tangent must be 'central' or 'jvp', got {tangent!r}")
    if t_end <= 0:
        raise ValueError(f"t_end must be positive, got {t_end}")
    start = time.perf_counter()
    shape, n, m, b = grid.shape, grid.n_points, n_exponents, n_trajectories
    gen = torch.Generator().manual_seed(seed)
    if v0 is None:
        v = 0.1 * torch.randn(b, n, dtype=torch.float64, generator=gen)
        v = v - v.mean(-1, keepdim=True)
    else:
        v = torch.as_tensor(v0, dtype=torch.float64).reshape(b, n)
    v = solver.advance(v.reshape(b, *shape), int(round(t_transient / solver.dt))).reshape(b, n)
    q = torch.randn(b, m, n, dtype=torch.float64, generator=gen)
    q = q - q.mean(-1, keepdim=True)
    q = torch.linalg.qr(q.transpose(-1, -2))[0].transpose(-1, -2)
    if grid.ndim == 1:
        energy = grid.energy
    else:
        pde_energy = getattr(solver.pde, "energy", None)
        energy = (lambda u: pde_energy(u, grid)) if pde_energy is not None else grid.energy
    steps = max(1, int(round(qr_interval / solver.dt)))
    n_intervals = max(1, int(round(t_end / (steps * solver.dt))))
    n_relax = max(0, int(round(t_tangent_transient / (steps * solver.dt))))
    log_r = torch.zeros(b, m, dtype=torch.float64)
    energy_sum = 0.0

    def flow(u):   # (..., n) flattened states
        return solver.advance(u.reshape(*u.shape[:-1], *shape), steps).reshape(*u.shape[:-1], n)

    for interval in range(n_relax + n_intervals):
        if tangent == "jvp":
            base = v[:, None, :].expand(b, m, n).contiguous()
            v_new, dv = jvp(flow, (base,), (q,))
            v = v_new[:, 0, :]
        else:
            rows = torch.cat([v[:, None, :], v[:, None, :] + epsilon * q, v[:, None, :] - epsilon * q], dim=1)
            out = flow(rows)
            v = out[:, 0, :]
            dv = (out[:, 1:m + 1] - out[:, m + 1:]) / (2 * epsilon)
        qr_q, qr_r = torch.linalg.qr(dv.transpose(-1, -2))
        q = qr_q.transpose(-1, -2)
        if interval < n_relax:
            continue
        log_r += torch.log(torch.abs(torch.diagonal(qr_r, dim1=-2, dim2=-1)))
        energy_sum += float(energy(v.reshape(b, *shape)).mean())
    t_total = n_intervals * steps * solver.dt
    per_run = log_r / t_total
    stderr = per_run.std(0) / max(1, b - 1) ** 0.5 if b > 1 else torch.full((m,), float("nan"))
    return {
        "exponents": per_run.mean(0).tolist(),
        "stderr": stderr.tolist(),
        "t_end": t_total,
        "n_trajectories": b,
        "mean_energy": energy_sum / n_intervals,
        "wall_s": time.perf_counter() - start,
    }
