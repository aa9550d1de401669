r"""Newton's method for equilibria and relative equilibria (traveling waves), and their spectra.

An equilibrium solves :math:`F(v) = \mathcal{L}v + \mathcal{P}f(v) = 0`; a traveling wave
:math:`v(x - ct)` solves :math:`F(v) + c\,v_x = 0` in its co-moving frame, with the speed
:math:`c` an extra unknown. Both families come in continuous translation orbits, so the Newton
system gets a phase condition :math:`\langle v - v_0, \partial_x v_0 \rangle = 0` (no shift
along the orbit relative to the initial guess :math:`v_0`) and a mean condition
:math:`\bar v = 0`. The overdetermined square-plus-two system is solved in the least-squares
sense with the dense Jacobian (:math:`N = 64` is small), with a backtracking line search.

On a box (a 2D grid, states ``grid.shape`` = ``(N_y, N_x)``) the same system is written over the
flattened grid of ``P = N_x N_y`` points, the translation and the speed along ``x``; the dense
Jacobian is ``P x P`` (:meth:`SpectralSolver.jacobian`), so Newton is meant for small boxes
(``N = 32``: 1024 unknowns). The spectrum (:func:`leading_eigenvalues`) of a box is found
matrix-free by default: ARPACK's implicitly restarted Arnoldi (:func:`scipy.sparse.linalg.eigs`,
``which="LR"``) on a Jacobian-vector product formed by :func:`torch.func.jvp` of
:meth:`SpectralSolver.rhs`, so ``N = 64`` (4096 unknowns) needs no dense matrix.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse.linalg
import torch

from .solver import SpectralSolver


@dataclass
class InvariantSolution:
    """A converged solution: state ``v`` (``grid.shape``), ``speed`` c (0 for equilibria), ``residual``."""

    v: np.ndarray
    speed: float
    residual: float
    iterations: int
    converged: bool


def residual_norm(solver: SpectralSolver, v, speed: float = 0.0) -> float:
    """Euclidean norm over the grid of the right-hand side in the frame moving at ``speed``."""
    r = solver.rhs(torch.as_tensor(v, dtype=torch.float64), speed=speed)
    return float(torch.linalg.vector_norm(r))


def _x_derivative(solver: SpectralSolver, v: torch.Tensor) -> torch.Tensor:
    """:math:`\\partial_x v` (physical, ``grid.shape``)."""
    grid = solver.grid
    if grid.ndim == 1:
        return torch.fft.irfft(grid.derivative(1) * torch.fft.rfft(v), n=grid.N)
    return grid.ifft(grid.derivative(1, 0) * grid.fft(v))


def newton_solve(solver: SpectralSolver, v0, speed0: float | None = None, tol: float = 1e-12,
                 max_iter: int = 60) -> InvariantSolution:
    """Newton iteration from guess ``v0``; ``speed0=None`` solves for an equilibrium (c = 0 fixed).

    Examples:
        >>> import torch
        >>> from ks_torchrl.solver import ks_solver
        >>> sol = newton_solve(ks_solver(), torch.zeros(64, dtype=torch.float64))
        >>> sol.converged, sol.residual < 1e-12
        (True, True)
    """
    traveling = speed0 is not None
    shape = solver.grid.shape
    v = torch.as_tensor(v0, dtype=torch.float64).clone().reshape(-1)
    v = v - v.mean()
    c = float(speed0) if traveling else 0.0
    v_ref = v.clone()
    ref_x = _x_derivative(solver, v_ref.reshape(shape)).reshape(-1)
    n = v.shape[-1]

    def equations(v, c):
        r = solver.rhs(v.reshape(shape), speed=c).reshape(-1)
        extra = torch.stack([v.mean(), torch.dot(v - v_ref, ref_x) / n])
        return torch.cat([r, extra])

    res = equations(v, c)
    it = 0
    for it in range(1, max_iter + 1):
        if float(torch.linalg.vector_norm(res[:n])) < tol:
            break
        jac = solver.jacobian(v.reshape(shape), speed=c)
        mean_row = torch.full((1, n), 1.0 / n, dtype=torch.float64)
        phase_row = (ref_x / n)[None, :]
        a = torch.cat([jac, mean_row, phase_row])
        if traveling:
            v_x = _x_derivative(solver, v.reshape(shape)).reshape(-1)
            col = torch.cat([v_x, torch.zeros(2, dtype=torch.float64)])[:, None]
            a = torch.cat([a, col], dim=1)
        step = scipy.linalg.lstsq(a.numpy(), -res.numpy(), lapack_driver="gelsd")[0]
        step = torch.from_numpy(step)
        norm0 = float(torch.linalg.vector_norm(res))
        alpha = 1.0
        while alpha > 1e-4:
            v_new = v + alpha * step[:n]
            c_new = c + alpha * float(step[n]) if traveling else 0.0
            res_new = equations(v_new, c_new)
            if float(torch.linalg.vector_norm(res_new)) < norm0 or alpha <= 1.5e-4:
                break
            alpha *= 0.5
        v, c, res = v_new, c_new, res_new
        if not torch.all(torch.isfinite(v)):
            break
    v = v.reshape(shape)
    r = residual_norm(solver, v, c)
    return InvariantSolution(v.numpy(), c, r, it, bool(np.isfinite(r) and r < max(tol, 1e-10)))


def jacobian_operator(solver: SpectralSolver, v, speed: float = 0.0,
                      mean_shift: float | None = None) -> scipy.sparse.linalg.LinearOperator:
    r"""The linearisation at ``v`` as a matrix-free :class:`~scipy.sparse.linalg.LinearOperator`
    on the flattened grid (``P x P``): :math:`x \mapsto J x` by :func:`torch.func.jvp` of
    :meth:`SpectralSolver.rhs`, restricted to zero-mean vectors.

    The mean direction (conserved, neutral) is given the eigenvalue ``mean_shift`` instead (default:
    one below the most negative real part of the linear symbol), far left of every eigenvalue of
    the zero-mean dynamics, so that it never enters a ``which="LR"`` search:
    :math:`A x = \Pi J \Pi x + \mu (1 - \Pi) x` with :math:`\Pi` the removal of the mean.
    """
    shape = solver.grid.shape
    v0 = torch.as_tensor(v, dtype=torch.float64).reshape(shape)
    n = v0.numel()
    if mean_shift is None:
        mean_shift = float(solver.linear_symbol.real.min()) - 1.0

    def f(u):
        return solver.rhs(u, speed=speed)

    def matvec(x):
        x = torch.as_tensor(np.asarray(x).reshape(-1))
        complex_in = torch.is_complex(x)
        parts = (x.real, x.imag) if complex_in else (x,)
        outs = []
        for p in parts:
            p = p.to(torch.float64)
            m = p.mean()
            jx = torch.func.jvp(f, (v0,), ((p - m).reshape(shape),))[1].reshape(-1)
            outs.append((jx - jx.mean() + mean_shift * m).numpy())
        return outs[0] + 1j * outs[1] if complex_in else outs[0]

    return scipy.sparse.linalg.LinearOperator((n, n), matvec=matvec,
                                              dtype=np.float64)


def leading_eigenvalues(solver: SpectralSolver, v, speed: float = 0.0, k: int = 8,
                        method: str | None = None, ncv: int | None = None, tol: float = 1e-12,
                        seed: int = 0) -> np.ndarray:
    r"""Leading ``k`` eigenvalues of the linearisation, sorted by real part (descending).

    The linearisation is taken in the co-moving frame for ``speed != 0`` and restricted to the
    zero-mean subspace (the mean is conserved, so its neutral direction is not part of the
    dynamics about a zero-mean solution). The neutral translation direction of each
    equilibrium (and each traveling wave in its frame) stays in the list as a zero eigenvalue.

    ``method="dense"`` (the default on a line) takes every eigenvalue of the dense Jacobian;
    ``method="arnoldi"`` (the default on a box) the ``k`` of largest real part by ARPACK on
    :func:`jacobian_operator` (``ncv`` Arnoldi vectors, default ``max(4k + 1, 40)``; ``tol`` its
    relative accuracy; ``seed`` the start vector's).
    """
    if method is None:
        method = "dense" if solver.grid.ndim == 1 else "arnoldi"
    if method not in ("dense", "arnoldi"):
        raise ValueError(f"method must be 'dense' or 'arnoldi', got {method!r}")
    if method == "arnoldi":
        op = jacobian_operator(solver, v, speed=speed)
        n = op.shape[0]
        ncv = min(n - 1, ncv or max(4 * k + 1, 40))
        start = np.random.default_rng(seed).standard_normal(n)
        eig = scipy.sparse.linalg.eigs(op, k=k, which="LR", ncv=ncv, tol=tol, v0=start - start.mean(),
                                       return_eigenvectors=False, maxiter=100 * n)
    else:
        jac = solver.jacobian(torch.as_tensor(v, dtype=torch.float64).reshape(solver.grid.shape),
                              speed=speed).numpy()
        n = jac.shape[0]
        ones = np.ones((n, 1)) / np.sqrt(n)
        basis = scipy.linalg.null_space(ones.T)  # orthonormal basis of zero-mean vectors (n, n-1)
        reduced = basis.T @ jac @ basis
        eig = scipy.linalg.eigvals(reduced)
    order = np.lexsort((-eig.imag, -eig.real))
    return eig[order][:k]
