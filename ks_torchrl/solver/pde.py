r"""Periodic PDEs :math:`v_t = \mathcal{L} v + \mathcal{N}(v) + g` on a line or in a box.

A :class:`PDE` is two things (the design of exponax: one scheme, many small PDE classes), both
given on a :class:`~ks_torchrl.solver.SpectralGrid` of any dimension:

* ``linear_operator(grid)``: the symbol of :math:`\mathcal{L}`, diagonal in Fourier space
  (treated implicitly or exactly by the steppers);
* ``nonlinear(v_hat, grid)``: the explicit term as a function of the spectral state, in Fourier
  space; ``nonlinear_multiplier(grid)`` is a diagonal factor of it that the steppers fold into
  their coefficients (:math:`\mathcal{N}(v) = m\,\mathrm{nonlinear}(\hat v)`; 1 by default).

:class:`SemilinearPDE` is the family :math:`\mathcal{N}(v) = \mathcal{P} f(v)`, a multiplier times
a pointwise function, given by three things:

* ``linear_symbol(q)``: the symbol :math:`\lambda(q)` of the linear operator, diagonal in Fourier
  space (treated implicitly or exactly by the steppers);
* ``nonlinear_symbol(q)``: the multiplier :math:`p(q)` applied to the pointwise term;
* ``pointwise(v)``: the pointwise nonlinearity :math:`f(v)`, with ``pointwise_derivative`` its
  derivative :math:`f'(v)` for Jacobians.

This covers the quadratic-flux family (Kuramoto-Sivashinsky, Burgers, KdV-Burgers) and the
reaction-diffusion family (:math:`p = 1`). Forcing :math:`g` is an extra explicit term.
"""
from __future__ import annotations

import torch


class PDE:
    """Base class of every PDE the solver steps: the linear symbol and the explicit term (module docstring).

    A subclass may set ``state_mean_free = True`` when the mean of its state has no meaning (a
    vorticity in a periodic box): the solver then also removes the mean of every forcing.
    """

    def linear_operator(self, grid) -> torch.Tensor:  # pragma: no cover - interface
        """The symbol of the linear operator, complex128, ``grid.spectral_shape``."""
        raise NotImplementedError

    def nonlinear_multiplier(self, grid) -> torch.Tensor:
        """A diagonal factor of the explicit term that the steppers fold into their coefficients."""
        return torch.ones(grid.spectral_shape, dtype=torch.complex128)

    def nonlinear(self, v_hat: torch.Tensor, grid) -> torch.Tensor:  # pragma: no cover - interface
        """The explicit term (before :meth:`nonlinear_multiplier`) of the spectral state ``v_hat``."""
        raise NotImplementedError


class SemilinearPDE(PDE):
    r"""Base class of :math:`v_t = \lambda(q) v + p(q) \widehat{f(v)}`: subclasses give the linear
    symbol, the nonlinear multiplier and ``f``. On a line ``q`` is the wavenumber; in a box it is
    :math:`|k|` (the symbols of an isotropic PDE, such as the 2D Swift-Hohenberg equation)."""

    def linear_operator(self, grid) -> torch.Tensor:
        return self.linear_symbol(_symbol_argument(grid))

    def nonlinear_multiplier(self, grid) -> torch.Tensor:
        return self.nonlinear_symbol(_symbol_argument(grid))

    def nonlinear(self, v_hat: torch.Tensor, grid) -> torch.Tensor:
        r""":math:`\widehat{f(v)}`: one inverse and one forward FFT around the pointwise ``f``."""
        return grid.fft(self.pointwise(grid.ifft(v_hat)))

    def linear_symbol(self, q: torch.Tensor) -> torch.Tensor:  # pragma: no cover - interface
        raise NotImplementedError

    def nonlinear_symbol(self, q: torch.Tensor) -> torch.Tensor:  # pragma: no cover - interface
        raise NotImplementedError

    def pointwise(self, v: torch.Tensor) -> torch.Tensor:  # pragma: no cover - interface
        raise NotImplementedError

    def pointwise_derivative(self, v: torch.Tensor) -> torch.Tensor:  # pragma: no cover
        raise NotImplementedError


def _symbol_argument(grid) -> torch.Tensor:
    """What a :class:`SemilinearPDE`'s symbols read: the wavenumber on a line, :math:`|k|` in a box (on the CPU)."""
    return grid.q.cpu() if grid.ndim == 1 else grid.wavenumber_norm.cpu()


class KuramotoSivashinsky(SemilinearPDE):
    r"""Kuramoto-Sivashinsky equation :math:`v_t + v v_x = -v_{xx} - v_{xxxx} + g`.

    Linear symbol :math:`\lambda(q) = q^2 - q^4` (unstable for :math:`0 < |q| < 1`),
    nonlinear term :math:`-v v_x = -\tfrac12 \partial_x (v^2)`, i.e. :math:`p(q) = -\tfrac{i q}{2}`
    and :math:`f(v) = v^2`. The mean mode has :math:`\lambda(0) = p(0) = 0`: the spatial mean of
    :math:`v` is conserved by the unforced equation.
    """

    def linear_symbol(self, q):
        q = q.to(torch.complex128)
        return q**2 - q**4

    def nonlinear_symbol(self, q):
        m = -0.5j * q.to(torch.complex128)
        m[-1] = 0.0  # odd derivative: no Nyquist component
        return m

    def pointwise(self, v):
        return v * v

    def pointwise_derivative(self, v):
        return 2.0 * v


class Burgers(SemilinearPDE):
    r"""Viscous Burgers equation :math:`v_t + v v_x = \nu v_{xx} + g` (:math:`\lambda = -\nu q^2`)."""

    def __init__(self, viscosity: float = 0.05):
        if not viscosity > 0:
            raise ValueError(f"viscosity must be positive, got {viscosity!r}")
        self.viscosity = float(viscosity)

    def linear_symbol(self, q):
        return -self.viscosity * q.to(torch.complex128) ** 2

    def nonlinear_symbol(self, q):
        m = -0.5j * q.to(torch.complex128)
        m[-1] = 0.0
        return m

    def pointwise(self, v):
        return v * v

    def pointwise_derivative(self, v):
        return 2.0 * v
