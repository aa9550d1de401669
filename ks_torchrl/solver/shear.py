r"""Global shear actuators in a box: body forces :math:`a_m \sin(k_m y)\,\mathbf e_x` (HydroGym's Kolmogorov actuation).

HydroGym's JAX Kolmogorov env (``hydrogym/jax/envs/kolmogorov.py``, ``KolmogorovFlow._control_field``)
drives its flow with 4 amplitudes :math:`a_1 .. a_4 \in [-0.5, 0.5]` of the body force
:math:`f_x = \sum_m a_m \sin(m y)`, :math:`f_y = 0`, at :math:`m = 4, 5, 6, 7` on :math:`[0, 2\pi]^2`
(``KolmogorovFlowParams.k1 .. k4``), the first one the base forcing's own wavenumber. The state
here is the vorticity :math:`\omega = v_x - u_y`, so a body force enters as its curl,
:math:`\partial_x f_y - \partial_y f_x = -a_m k_m \cos(k_m y)`: the sign convention of
:class:`~ks_torchrl.solver.KolmogorovFlow`, whose forcing :math:`-\chi n \cos(n y)` is the curl of
:math:`\chi \sin(n y)\,\mathbf e_x`. With ``profile="sin"`` (default) mode :math:`m` of amplitude
:math:`a` is therefore exactly the base forcing's shape at wavenumber :math:`m`, and an amplitude
:math:`a = -1` at :math:`m = n` would cancel the base force.

HydroGym's code applies something else (``PseudoSpectralNavierStokes2D.control_term``: ``kx * cfy_hat -
ky * cfx_hat``, without the :math:`2\pi i` that its ``forcing_term`` has, on a mesh built with
``linspace(0, 2 pi, 64)`` that includes the end point): on a periodic sample its vorticity forcing
is :math:`-a\,(m / 2\pi)\sin(m y)`, the curl of :math:`-(a / 2\pi)\cos(m y)\,\mathbf e_x`, a quarter
period off the stated force and 2 pi times weaker. ``profile="cos", gain=-1 / (2 pi)`` builds that
(on the periodic grid; HydroGym's end point also detunes the wave by 1/63).

Each shape depends on y alone, has zero mean (``m >= 1``) and is not localised: the actuators have
no positions (no per-actuator agents or cells). Shapes are ``(n, N_y, N_x)`` and forcings
``(*batch, N_y, N_x)``, as :class:`~ks_torchrl.solver.GaussianActuators` has them.
"""
from __future__ import annotations

import math

import torch

from .grid import SpectralGrid

#: HydroGym's four shear wavenumbers on :math:`[0, 2\pi]` (``KolmogorovFlowParams.k1 .. k4``).
HYDROGYM_MODES = (4, 5, 6, 7)
PROFILES = ("sin", "cos")


class ShearActuators:
    r"""Forcing shapes :math:`\phi_m = -\,\mathrm{gain}\;k_m \cos(k_m y)` (the curl of the body force
    :math:`\mathrm{gain}\,\sin(k_m y)\,\mathbf e_x`, ``profile="sin"``) or :math:`\mathrm{gain}\;k_m \sin(k_m y)`
    (of :math:`\mathrm{gain}\,\cos(k_m y)\,\mathbf e_x`, ``profile="cos"``), :math:`k_m = 2\pi m / L_y`,
    one per entry of ``wavenumbers`` (integer periods over :math:`L_y`), and forcing :math:`g = \sum_m a_m \phi_m`.

    Examples:
        >>> grid = SpectralGrid((2 * math.pi, 2 * math.pi), (32, 32))
        >>> act = ShearActuators(grid)
        >>> act.shapes.shape, act.n_actuators
        (torch.Size([4, 32, 32]), 4)
        >>> act.forcing(torch.zeros(8, 4, dtype=torch.float64)).shape
        torch.Size([8, 32, 32])
    """

    def __init__(self, grid: SpectralGrid, wavenumbers=HYDROGYM_MODES, profile: str = "sin", gain: float = 1.0):
        if grid.ndim != 2:
            raise ValueError(f"shear actuators need a 2D grid, got a {grid.ndim}D one")
        modes = list(wavenumbers)
        if not modes or not all(isinstance(m, int) and not isinstance(m, bool) and 1 <= m < grid.sizes[1] // 2
                                for m in modes):
            raise ValueError(f"shear wavenumbers must be integers from 1 to below N_y / 2 = {grid.sizes[1] // 2}, "
                             f"got {wavenumbers!r}")
        if len(set(modes)) != len(modes):
            raise ValueError(f"shear wavenumbers must differ, got {wavenumbers!r}")
        if profile not in PROFILES:
            raise ValueError(f"unknown shear profile {profile!r}; valid: {', '.join(PROFILES)}")
        if not (gain != 0 and math.isfinite(gain)):
            raise ValueError(f"gain must be a non-zero number, got {gain!r}")
        self.grid, self.wavenumbers, self.profile, self.gain = grid, tuple(modes), profile, float(gain)
        y = grid.points[..., 1]                                                  # (N_y, N_x)
        k = torch.tensor([2 * math.pi * m / grid.lengths[1] for m in modes], dtype=torch.float64)[:, None, None]
        shapes = -k * torch.cos(k * y) if profile == "sin" else k * torch.sin(k * y)
        self.shapes = (self.gain * shapes).to(grid.device, grid.dtype)

    @property
    def n_actuators(self) -> int:
        return self.shapes.shape[0]

    def body_force(self, amplitudes: torch.Tensor) -> torch.Tensor:
        """The body force's x component :math:`f_x(y)` ``(*batch, N_y, N_x)`` of ``amplitudes``
        ``(*batch, n_actuators)`` (its y component is zero): what :meth:`forcing` is the curl of."""
        y = self.grid.points[..., 1].to(self.shapes)
        k = torch.tensor([2 * math.pi * m / self.grid.lengths[1] for m in self.wavenumbers]).to(self.shapes)
        profiles = (torch.sin if self.profile == "sin" else torch.cos)(k[:, None, None] * y)
        return self.gain * torch.einsum("...m,myx->...yx", amplitudes.to(self.shapes.dtype), profiles)

    def forcing(self, amplitudes: torch.Tensor) -> torch.Tensor:
        """Forcing field ``amplitudes @ shapes``: shape ``(*batch, N_y, N_x)`` from ``(*batch, n_actuators)``."""
        if amplitudes.shape[-1] != self.n_actuators:
            raise ValueError(
                f"amplitudes must have last dimension {self.n_actuators}, got shape {tuple(amplitudes.shape)}")
        out = amplitudes.to(self.shapes.dtype) @ self.shapes.flatten(1)
        return out.reshape(*out.shape[:-1], *self.grid.shape)


__all__ = ["HYDROGYM_MODES", "ShearActuators"]
