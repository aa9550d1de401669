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

    **In a box** (a 2D grid): ``positions`` ``(n, 2)`` (x, y) are required (:func:`lattice`), the
    distance is wrapped along both axes, the normalisation is ``"peak"`` or ``"area"``
    (:math:`1/2\pi\sigma^2`), and with ``mean_free`` (default) each shape has its mean removed
    (the forcing a periodic box's vorticity can take; it is what the solver applies in any case).
    Shapes are ``(n, N_y, N_x)`` and forcings ``(*batch, N_y, N_x)``.

    Examples:
        >>> grid = SpectralGrid(22.0, 64)
        >>> act = GaussianActuators(grid)
        >>> act.shapes.shape
        torch.Size([4, 64])
        >>> act.forcing(torch.zeros(8, 4, dtype=torch.float64)).shape
        torch.Size([8, 64])
    """

    def __init__(self, grid: SpectralGrid, positions=None, sigma: float = 0.4,
                 normalisation: str = "std", gain: float = 1.0, mean_free: bool = True):
        if normalisation in RENAMED:
            raise ValueError(f"normalisation {normalisation!r} was renamed to {RENAMED[normalisation]!r}")
        if normalisation not in NORMALISATIONS:
            raise ValueError(f"unknown normalisation {normalisation!r}; valid: {sorted(NORMALISATIONS)}")
        if not sigma > 0:
            raise ValueError(f"sigma must be positive, got {sigma!r}")
        if not gain > 0:
            raise ValueError(f"gain must be positive, got {gain!r}")
        self.grid = grid
        self.sigma, self.gain = float(sigma), float(gain)
        self.normalisation = normalisation
        variance = _VARIANCE.get(normalisation, lambda s: s**2)(sigma)
        if grid.ndim == 1:
            L = grid.L
            if positions is None:
                positions = [0.0, L / 4, L / 2, 3 * L / 4]
            self.positions = torch.as_tensor(positions, dtype=torch.float64).reshape(-1)
            x = grid.x.to(torch.float64).cpu()
            d = torch.remainder(x[None, :] - self.positions[:, None] + L / 2, L) - L / 2
            shapes = self.gain * NORMALISATIONS[normalisation](sigma) * torch.exp(-(d**2) / (2 * variance))
        else:
            if normalisation not in PLANE_NORMALISATIONS:
                raise ValueError(f"normalisation {normalisation!r} is a line's; in a box: {sorted(PLANE_NORMALISATIONS)}")
            if positions is None:
                raise ValueError("actuators in a box need their positions ((n, 2) coordinates, e.g. from lattice())")
            self.positions = check_positions(grid, positions, "actuator")
            r2 = grid.wrapped_offsets(self.positions).pow(2).sum(-1)             # (N_y, N_x, n)
            shapes = self.gain * PLANE_NORMALISATIONS[normalisation](sigma) * torch.exp(-r2 / (2 * variance))
            shapes = shapes.permute(2, 0, 1)
            if mean_free:   # a vorticity source in a periodic box has no mean (the solver removes it anyway)
                shapes = shapes - shapes.mean(dim=(-2, -1), keepdim=True)
        self.shapes = shapes.to(grid.device, grid.dtype)

    @property
    def n_actuators(self) -> int:
        return self.shapes.shape[0]

    def forcing(self, amplitudes: torch.Tensor) -> torch.Tensor:
        """Forcing field ``amplitudes @ shapes``: shape ``(*batch, N)`` from ``(*batch, n_actuators)``."""
        if amplitudes.shape[-1] != self.n_actuators:
            raise ValueError(
                f"amplitudes must have last dimension {self.n_actuators}, got shape {tuple(amplitudes.shape)}")
        out = amplitudes.to(self.shapes.dtype) @ self.shapes.flatten(1)
        return out if self.grid.ndim == 1 else out.reshape(*out.shape[:-1], *self.grid.shape)


#: Prefactor of each Gaussian shape in a box, by name.
PLANE_NORMALISATIONS = {"peak": lambda sigma: 1.0, "area": lambda sigma: 1.0 / (2 * math.pi * sigma**2)}


def lattice(lengths, counts, offset: float = 0.0) -> list[list[float]]:
    """Positions ``(m_x * m_y, 2)`` of an ``m_x x m_y`` lattice on the box ``lengths`` (x, y):
    ``((i + offset) L_x / m_x, (j + offset) L_y / m_y)``, x fastest (the order of the agents).
    ``offset=0.5`` staggers a lattice by half a spacing.

    Examples:
        >>> lattice((4.0, 2.0), (2, 2))
        [[0.0, 0.0], [2.0, 0.0], [0.0, 1.0], [2.0, 1.0]]
    """
    (Lx, Ly), (mx, my) = lengths, counts
    for m in (mx, my):
        if not (isinstance(m, int) and not isinstance(m, bool) and m >= 1):
            raise ValueError(f"a lattice's counts must be positive integers, got {counts!r}")
    return [[(i + offset) * Lx / mx, (j + offset) * Ly / my] for j in range(my) for i in range(mx)]


def check_positions(grid: SpectralGrid, positions, what: str) -> torch.Tensor:
    """Positions ``(n, 2)`` in a box as float64, each inside ``[0, L_x) x [0, L_y)`` (one-line error naming the first outside)."""
    positions = torch.as_tensor(positions, dtype=torch.float64)
    if positions.dim() != 2 or positions.shape[-1] != 2 or positions.shape[0] < 1:
        raise ValueError(f"{what} positions in a box must have shape (n, 2), got {tuple(positions.shape)}")
    lengths = torch.tensor(grid.lengths, dtype=torch.float64)
    outside = ((positions < 0) | (positions >= lengths)).any(-1)
    if bool(outside.any()):
        bad = positions[int(torch.nonzero(outside)[0])].tolist()
        raise ValueError(f"{what} at {bad} lies outside the box [0, {grid.lengths[0]:g}) x [0, {grid.lengths[1]:g})")
    return positions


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
        self.grid = grid
        if grid.ndim == 1:
            L = grid.L
            if positions is None:
                positions = [L / 8, 3 * L / 8, 5 * L / 8, 7 * L / 8]
            self.positions = torch.as_tensor(positions, dtype=torch.float64).reshape(-1)
        else:
            if positions is None:
                raise ValueError("sensors in a box need their positions ((n, 2) coordinates, e.g. from lattice())")
            self.positions = check_positions(grid, positions, "sensor")
        self.matrix = grid.evaluation_matrix(self.positions).to(grid.dtype)

    @property
    def n_sensors(self) -> int:
        return self.matrix.shape[1]

    def __call__(self, v: torch.Tensor) -> torch.Tensor:
        v = v.to(self.matrix.dtype)
        return (v if self.grid.ndim == 1 else v.flatten(-2)) @ self.matrix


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
        spacing = max(grid.spacing)
        if not sigma >= spacing:
            raise ValueError(f"sensor sigma={sigma!r} is narrower than the grid spacing {spacing:.3g}: "
                             "use point sensors (sensor sigma 0) or a wider average")
        self.grid, self.sigma = grid, float(sigma)
        if grid.ndim == 1:
            L = grid.L
            if positions is None:
                positions = evenly_spaced(L, 4, 0.5)
            self.positions = torch.as_tensor(positions, dtype=torch.float64).reshape(-1)
            x = grid.x.to(torch.float64).cpu()
            d = torch.remainder(x[:, None] - self.positions[None, :] + L / 2, L) - L / 2
            w = torch.exp(-(d**2) / (2 * self.sigma**2))
        else:
            if positions is None:
                raise ValueError("sensors in a box need their positions ((n, 2) coordinates, e.g. from lattice())")
            self.positions = check_positions(grid, positions, "sensor")
            r2 = grid.wrapped_offsets(self.positions).pow(2).sum(-1).reshape(grid.n_points, -1)
            w = torch.exp(-r2 / (2 * self.sigma**2))
        self.matrix = (w / w.sum(0, keepdim=True)).to(grid.device, grid.dtype)
