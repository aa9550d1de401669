"""The dense backend of :class:`~ks_torchrl.solver.SpectralSolver`: its stage plan as N x N matrices."""
from __future__ import annotations

import torch

from .adjoint import dense_stage_values


class DensePlan:
    r"""A solver's stage plan as dense real :math:`N \times N` matrices acting on physical states.

    Every coefficient of a plan is a diagonal (per-wavenumber) operator :math:`c`, so in physical
    space it is the circulant matrix :math:`M_c` with :math:`v M_c = \mathrm{irfft}(c\,
    \mathrm{rfft}(v))`, and a stage is ``U_i = x X_i + sum_j f(U_j) C_ij + g G_i``: matrix
    products and the pointwise nonlinearity, no FFT. The products cost :math:`O(N^2)` per plant
    against the FFT's :math:`O(N \log N)`, but at :math:`N = 64` one small GEMM is cheaper than
    an FFT call and the whole step becomes a handful of kernels that ``torch.compile`` can run
    without Python in between (measured in ``ks-torchrl bench solver``). Written here because
    no library offers a spectral stepper as dense operators; the matrices are built from the
    same plan as the FFT path, with ``torch.fft``, so both agree to round-off (tested).
    """

    def __init__(self, solver: "SpectralSolver"):
        n, dtype, device = solver.grid.N, solver.dtype, solver.device
        eye = torch.eye(n, dtype=torch.float64, device=device)
        eye_hat = torch.fft.rfft(eye, dim=-1)

        def matrix(coef):
            return torch.fft.irfft(coef.to(torch.complex128) * eye_hat, n=n, dim=-1).to(dtype)

        stages = solver.plan.stages
        self.pointwise = solver.pde.pointwise
        self.pointwise_derivative = solver.pde.pointwise_derivative
        self.dtype = dtype
        xs = [matrix(st.x_coef) for st in stages if st.x_coef is not None]
        self.x_all = torch.cat(xs, dim=1) if xs else None           # (N, N * stages with x)
        self.layout = tuple((st.x_coef is not None, tuple(j for j, _ in st.f_terms)) for st in stages)
        self.f_mats = tuple(tuple(matrix(c) for _, c in st.f_terms) for st in stages)
        mean_free = torch.ones(n // 2 + 1, dtype=torch.complex128, device=device)
        if solver.conserve_mean:
            mean_free[0] = 0.0
        self.g_mats = [None if st.g_coef is None else matrix(st.g_coef * mean_free) for st in stages]
        # the adjoint sweep's matrices: transposes, contiguous
        self.adjoint_layout = tuple((has_x, sources, m is not None)
                                    for (has_x, sources), m in zip(self.layout, self.g_mats))
        gs = [m for m in self.g_mats if m is not None]
        self.g_all = torch.cat(gs, dim=1) if gs else None            # (N, N * stages with g)
        self.x_all_t = None if self.x_all is None else self.x_all.T.contiguous()
        self.f_mats_t = tuple(tuple(m.T.contiguous() for m in mats) for mats in self.f_mats)
        self.g_all_t = None if self.g_all is None else self.g_all.T.contiguous()

    def forcing_terms(self, g, v):
        """Per stage, the forcing's contribution ``g G_i`` (constant over the steps of a call)."""
        if g is None:
            return [None] * len(self.g_mats)
        g = torch.as_tensor(g, dtype=self.dtype, device=v.device)
        return [None if m is None else g @ m for m in self.g_mats]

    def steps(self, v, forcing, n_steps: int):
        return dense_steps(v, self.x_all, self.f_mats, tuple(forcing), self.layout, self.pointwise, n_steps)


def dense_steps(v, x_all, f_mats, forcing, layout, pointwise, n_steps: int):
    """``n_steps`` steps of a :class:`DensePlan`, as a function of tensors and constants only.

    ``layout`` holds, per stage, whether it has a state term and the stages its nonlinear terms
    read; ``f_mats`` the matching matrices. Written without attribute look-ups so that the
    guards of its compiled version are cheap (they are checked on every call).
    """
    for _ in range(n_steps):
        v = dense_stage_values(v, x_all, f_mats, forcing, layout, pointwise)[-1]
    return v


__all__ = ["DensePlan", "dense_steps"]
