"""Gaussian actuators (forcing shapes) and point sensors on a periodic grid."""
from __future__ import annotations

import math

import torch

from .grid import SpectralGrid

#: Prefactor of each Gaussian shape, by name.
NORMALISATIONS = {
    # The paper's formula: (2 pi sigma)^(-1/2) exp(-(x - x_i)^2 / (2 sigma^2)). Note the
    # sigma, not sigma^2, under the root: this is not the unit-area Gaussian. Default. Sigma is
    # read as a standard deviation in the exponent, hence the name (called "seed" before).
    "std": lambda sigma: (2 * math.pi * sigma) ** -0.5,
    # Peak value 1, as in codes derived from the paper.
    "peak": lambda sigma: 1.0,
    # Unit area on the line, (2 pi sigma^2)^(-1/2).
    "area": lambda sigma: (2 * math.pi * sigma**2) ** -0.5,
    # The paper's words, "sigma the variance": the unit-area Gaussian of variance sigma,
    # (2 pi sigma)^(-1/2) exp(-(x - x_i)^2 / (2 sigma)) (the paper's prefactor; the exponent read
    # with the variance), i.e. "area" with standard deviation sqrt(sigma).
    "variance": lambda sigma: (2 * math.pi * sigma) ** -0.5,
}

#: Old names of normalisations, by the name they have now: a policy file or checkpoint saved
#: before a rename still says the old one (:func:`ks_torchrl.pipeline.config.saved_config` maps it).
RENAMED = {"seed": "std"}

#: Variance of each Gaussian shape for a given ``sigma``, by normalisation (sigma^2 unless said).
_VARIANCE = {"variance": lambda sigma: sigma}


class GaussianActuators:
    r"""Actuator shapes :math:`\phi_i(x) = c\,\exp(-d(x, x_i)^2 / 2\sigma^2)` and forcing :math:`g = \sum_i a_i \phi_i`.

    :math:`d(x, x_i)` is the distance wrapped around the period (in :math:`[-L/2, L/2)`), so a
    shape centred at 0 is continuous across the boundary. ``normalisation`` picks :math:`c`:
    ``"std"`` (default) is the paper's :math:`(2\pi\sigma)^{-1/2}`, ``"peak"`` gives
    :math:`c = 1`, ``"area"`` the unit-area :math:`(2\pi\sigma^2)^{-1/2}`; ``"variance"`` reads
    :math:`\sigma` as the variance, as the paper's text does: the unit-area
    :math:`(2\pi\sigma)^{-1/2}\exp(-d^2/2\sigma)` (standard deviation :math:`\sqrt\sigma`,
    1.58x the area of ``"std"`` at :math:`\sigma = 0.4`). ``gain`` multiplies every shape (Peitz
    et al. 2024 use ``"peak"`` shapes of gain 7.5). Defaults: the paper's 4 actuators at
    :math:`0, L/4, L/2, 3L/4` with :math:`\sigma = 0.4`.

    Examples:
        >>> grid = SpectralGrid(22.0, 64)
        >>> act = GaussianActuators(grid)
        >>> act.shapes.shape
        torch.Size([4, 64])
        >>> act.forcing(torch.zeros(8, 4, dtype=torch.float64)).shape
        torch.Size([8, 64])
    """

    def __init__(self, grid: SpectralGrid, positions=None, sigma: float = 0.4,
                 normalisation: str = "std", gain: float = 1.0):
        if normalisation in RENAMED:
            raise ValueError(f"normalisation {normalisation!r} was renamed to {RENAMED[normalisation]!r}")
        if normalisation not in NORMALISATIONS:
            raise ValueError(f"unknown normalisation {normalisation!r}; valid: {sorted(NORMALISATIONS)}")
        if not sigma > 0:
            raise ValueError(f"sigma must be positive, got {sigma!r}")
        if not gain > 0:
            raise ValueError(f"gain must be positive, got {gain!r}")
        L = grid.L
        if positions is None:
            positions = [0.0, L / 4, L / 2, 3 * L / 4]
        self.grid = grid
        self.positions = torch.as_tensor(positions, dtype=torch.float64).reshape(-1)
        self.sigma, self.gain = float(sigma), float(gain)
        self.normalisation = normalisation
        x = grid.x.to(torch.float64).cpu()
        d = torch.remainder(x[None, :] - self.positions[:, None] + L / 2, L) - L / 2
        variance = _VARIANCE.get(normalisation, lambda s: s**2)(sigma)
        shapes = self.gain * NORMALISATIONS[normalisation](sigma) * torch.exp(-(d**2) / (2 * variance))
        self.shapes = shapes.to(grid.device, grid.dtype)

    @property
    def n_actuators(self) -> int:
        return self.shapes.shape[0]

    def forcing(self, amplitudes: torch.Tensor) -> torch.Tensor:
        """Forcing field ``amplitudes @ shapes``: shape ``(*batch, N)`` from ``(*batch, n_actuators)``."""
        if amplitudes.shape[-1] != self.n_actuators:
            raise ValueError(
                f"amplitudes must have last dimension {self.n_actuators}, got shape {tuple(amplitudes.shape)}")
        return amplitudes.to(self.shapes.dtype) @ self.shapes


def evenly_spaced(L: float, n: int, offset: float = 0.0) -> list[float]:
    """``n`` positions ``(i + offset) L / n`` around the period: the actuators (``offset=0``) and
    the staggered sensors (``offset=0.5``) of the paper's layout at any ``L`` and count.

    Examples:
        >>> evenly_spaced(22.0, 4), evenly_spaced(22.0, 4, 0.5)
        ([0.0, 5.5, 11.0, 16.5], [2.75, 8.25, 13.75, 19.25])
    """
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"the count of positions must be a positive integer, got {n!r}")
    return [(i + offset) * L / n for i in range(n)]


class PointSensors:
    """Point values of ``v`` at arbitrary positions (exact Fourier interpolation, off-grid allowed).

    Defaults: the paper's 4 sensors at L/8, 3L/8, 5L/8, 7L/8.

    Examples:
        >>> grid = SpectralGrid(22.0, 64)
        >>> PointSensors(grid)(torch.zeros(3, 64, dtype=torch.float64)).shape
        torch.Size([3, 4])
    """

    def __init__(self, grid: SpectralGrid, positions=None):
        L = grid.L
        if positions is None:
            positions = [L / 8, 3 * L / 8, 5 * L / 8, 7 * L / 8]
        self.grid = grid
        self.positions = torch.as_tensor(positions, dtype=torch.float64).reshape(-1)
        self.matrix = grid.evaluation_matrix(self.positions).to(grid.dtype)

    @property
    def n_sensors(self) -> int:
        return self.matrix.shape[1]

    def __call__(self, v: torch.Tensor) -> torch.Tensor:
        return v.to(self.matrix.dtype) @ self.matrix


class GaussianSensors(PointSensors):
    r"""Local averages of ``v`` around each position, weighted by a Gaussian of standard deviation
    ``sigma``: :math:`y_i = \sum_j w_{ij} v(x_j)` with :math:`w_{ij} \propto \exp(-d(x_j, x_i)^2 / 2\sigma^2)`
    over the grid, the weights of a sensor summing to 1 (the sensors of Peitz et al. 2024, whose
    agents read the field near their actuator). Written here because it is one weight matrix on
    the grid; ``sigma`` must span at least a grid spacing (a narrower one is a point sensor).

    Examples:
        >>> grid = SpectralGrid(22.0, 64)
        >>> sensors = GaussianSensors(grid, [0.0, 11.0], sigma=1.0)   # an average of a constant is the constant
        >>> torch.allclose(sensors(torch.ones(3, 64, dtype=torch.float64)), torch.ones(3, 2, dtype=torch.float64))
        True
    """

    def __init__(self, grid: SpectralGrid, positions=None, sigma: float = 1.0):
        spacing = grid.L / grid.N
        if not sigma >= spacing:
            raise ValueError(f"sensor sigma={sigma!r} is narrower than the grid spacing {spacing:.3g}: "
                             "use point sensors (sensor sigma 0) or a wider average")
        L = grid.L
        if positions is None:
            positions = evenly_spaced(L, 4, 0.5)
        self.grid, self.sigma = grid, float(sigma)
        self.positions = torch.as_tensor(positions, dtype=torch.float64).reshape(-1)
        x = grid.x.to(torch.float64).cpu()
        d = torch.remainder(x[:, None] - self.positions[None, :] + L / 2, L) - L / 2
        w = torch.exp(-(d**2) / (2 * self.sigma**2))
        self.matrix = (w / w.sum(0, keepdim=True)).to(grid.device, grid.dtype)
