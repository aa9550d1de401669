r"""Two-dimensional incompressible flow in vorticity form: Kolmogorov flow.

.. math::
    \omega_t + \mathbf u\cdot\nabla\omega = \nu\Delta\omega - \alpha\,\omega + f + g,\qquad
    \Delta\psi = -\omega,\quad \mathbf u = (\psi_y, -\psi_x),

on the periodic box :math:`[0, L_x) \times [0, L_y)`, with :math:`\omega = v_x - u_y` and the
forcing :math:`f = -\chi n \cos(n y)`, the curl of the body force :math:`\chi \sin(n y)\,\mathbf e_x`.
In the scaling of Chandler & Kerswell (2013, JFM 722) :math:`\chi = 1`, :math:`\nu = 1/Re` on
:math:`[0, 2\pi]^2`; the laminar flow is :math:`u = \chi \sin(n y) / (\nu n^2 + \alpha)`, with
vorticity :math:`\omega_L = -\chi n \cos(n y) / (\nu n^2 + \alpha)` (:meth:`KolmogorovFlow.laminar`).

The state is the vorticity's point values ``(*batch, N_y, N_x)`` (x on the last axis). The
advection is evaluated pseudo-spectrally: the velocity and the vorticity's gradient are formed
in Fourier space, taken to the grid, multiplied there and taken back, with the 2/3 rule as
exponax applies it (:func:`exponax_dealias_mask`: on the operands and on the product), so that
the two codes step the same discrete equation (:meth:`KolmogorovFlow.nonlinear` says how the
transforms are arranged).
"""
from __future__ import annotations

import math

import torch

from .actuation import check_positions
from .pde import PDE


def exponax_dealias_mask(grid, fraction: float = 2.0 / 3.0) -> torch.Tensor:
    """Boolean mask of the modes kept by the 2/3 rule as exponax 0.2 writes it:
    ``|n_i| <= fraction * (N_i // 2) - 1`` along every axis (at ``N = 64``: ``|n| <= 20``, one
    mode inside Orszag's ``|n| < N / 3``), shape ``grid.spectral_shape``."""
    masks = []
    for axis, n in enumerate(grid.sizes):   # x, then y
        cutoff = fraction * (n // 2) - 1
        index = (torch.arange(n // 2 + 1) if axis == 0 else torch.fft.fftfreq(n, 1.0 / n).abs())
        masks.append(index <= cutoff)
    return masks[1][:, None] & masks[0][None, :]


#: Up to this many grid points over a batch (batch x N_y x N_x), :meth:`KolmogorovFlow.nonlinear`
#: takes the four operands to the grid in one batched transform; above, one at a time.
STACKED_POINTS = 16384


class KolmogorovFlow(PDE):
    r"""Kolmogorov flow in vorticity form (module docstring): linear symbol
    :math:`-\nu|k|^2 - \alpha`, explicit term :math:`-\mathbf u\cdot\nabla\omega + f`.

    Args:
        Re: the Reynolds number, :math:`\nu = 1/Re` (Chandler & Kerswell's scaling, :math:`\chi = 1`).
        n: the forcing wavenumber (the forcing varies as :math:`\cos(n y)`; ``n L_y / 2\pi`` must be
            an integer).
        drag: the linear drag :math:`\alpha \ge 0` (exponax's ``drag`` is :math:`-\alpha`).
        amplitude: :math:`\chi`, the body force's amplitude.
        dealias_fraction: the 2/3 rule's fraction (:func:`exponax_dealias_mask`); ``None`` keeps every mode.

    Examples:
        >>> from ks_torchrl.solver import SpectralSolver
        >>> pde = KolmogorovFlow(Re=40.0, n=4)
        >>> solver = SpectralSolver(pde, L=(2 * math.pi, 2 * math.pi), N=(32, 32), dt=0.01, scheme="etdrk2")
        >>> w = pde.laminar(solver.grid)
        >>> bool((solver.advance(w, 100) - w).abs().max() < 1e-10 * w.abs().max())   # steady
        True
    """

    #: the mean vorticity of a periodic box is zero: the solver removes the mean of every forcing
    state_mean_free = True

    def __init__(self, Re: float = 40.0, n: int = 4, drag: float = 0.0, amplitude: float = 1.0,
                 dealias_fraction: float | None = 2.0 / 3.0):
        if not (isinstance(Re, (int, float)) and Re > 0 and math.isfinite(Re)):
            raise ValueError(f"Re must be a positive number, got {Re!r}")
        if not (isinstance(n, int) and not isinstance(n, bool) and n >= 1):
            raise ValueError(f"the forcing wavenumber n must be a positive integer, got {n!r}")
        if not (isinstance(drag, (int, float)) and drag >= 0):
            raise ValueError(f"drag must be >= 0, got {drag!r}")
        self.Re, self.n, self.drag, self.amplitude = float(Re), n, float(drag), float(amplitude)
        self.viscosity = 1.0 / self.Re
        self.dealias_fraction = dealias_fraction
        self._cache: dict = {}

    def _check_grid(self, grid) -> None:
        if grid.ndim != 2:
            raise ValueError(f"Kolmogorov flow needs a 2D grid, got a {grid.ndim}D one")
        periods = self.n * grid.lengths[1] / (2 * math.pi)
        if abs(periods - round(periods)) > 1e-9:
            raise ValueError(f"the forcing cos({self.n} y) is not periodic on L_y={grid.lengths[1]!r}")

    def linear_operator(self, grid) -> torch.Tensor:
        self._check_grid(grid)
        return (-self.viscosity * grid.wavenumber_squared.cpu() - self.drag).to(torch.complex128)

    def forcing(self, grid) -> torch.Tensor:
        """The vorticity forcing :math:`f = -\\chi n\\cos(n y)` on the grid, float64 ``grid.shape``."""
        self._check_grid(grid)
        y = grid.points[..., 1]
        return -self.amplitude * self.n * torch.cos(self.n * y)

    def laminar(self, grid) -> torch.Tensor:
        """The laminar vorticity :math:`\\omega_L = f / (\\nu n^2 + \\alpha)`, in the grid's dtype and device."""
        return (self.forcing(grid) / (self.viscosity * self.n**2 + self.drag)).to(grid.device, grid.dtype)

    def _operators(self, grid, dtype):
        key = (grid.shape, grid.lengths, str(grid.device), dtype)
        if key not in self._cache:
            self._check_grid(grid)
            mask = (torch.ones(grid.spectral_shape, dtype=torch.bool) if self.dealias_fraction is None
                    else exponax_dealias_mask(grid, self.dealias_fraction))
            # the four operands of the advection, from omega_hat: u = psi_y, v = -psi_x, omega_x, omega_y
            ops = torch.stack([*velocity_multipliers(grid), grid.derivative(1, 0), grid.derivative(1, 1)]) * mask
            f_hat = grid.fft(self.forcing(grid))
            # the columns k_x < kept hold every mode the mask keeps and the forcing: the transforms
            # along y run on those alone (at N_x = 64 the 2/3 rule keeps 21 of 33)
            used = mask.any(0) | (f_hat != 0).any(0)
            kept = int(used.nonzero().max()) + 1
            real = torch.float32 if dtype == torch.complex64 else torch.float64
            full = (ops.to(grid.device, dtype), (-mask.to(real)).to(grid.device), f_hat.to(grid.device, dtype))
            self._cache[key] = (full, tuple(t[..., :kept].contiguous() for t in full), kept)
        return self._cache[key]

    def nonlinear(self, w_hat: torch.Tensor, grid) -> torch.Tensor:
        r""":math:`-\widehat{\mathbf u\cdot\nabla\omega} + \hat f`: the four operands on the grid, their
        products, one forward FFT of the sum.

        Up to :data:`STACKED_POINTS` grid points over the batch, the four operands go through one
        batched ``irfftn`` (the fewest calls: at batch 1 the calls' overhead is most of a step).
        Above, they are taken to the grid one at a time, ``u w_x`` formed before ``v`` and ``w_y``
        are (the transients stay two fields of the batch), and each 2D transform is its two 1D
        passes, the one along y on the columns ``k_x`` that the 2/3 rule keeps only (the others are
        zero in the operands and dropped from the product): the same sums, to round-off. Measured
        against the batched form at N = 64, batch 16, one thread: 1.2-1.4x the steps/s in CPU time,
        1.5-2.2x in wall time in float64 (the batched transform's transients grew and shrank the
        heap every call, and the pages came back faulting), 1.1x in float32.
        """
        full, columns, kept = self._operators(grid, w_hat.dtype)
        if w_hat[..., 0, 0].numel() * grid.n_points <= STACKED_POINTS:
            ops, negative_mask, f_hat = full
            u, v, wx, wy = grid.ifft(w_hat.unsqueeze(-3) * ops).unbind(-3)   # (*batch, 4, N_y, N_x)
            return torch.addcmul(f_hat, grid.fft(torch.addcmul(u * wx, v, wy)), negative_mask)
        ops, negative_mask, f_hat = columns
        n_x = grid.sizes[0]
        w = w_hat[..., :kept]

        def field(op):
            return torch.fft.irfft(torch.fft.ifft(w * op, dim=-2), n=n_x, dim=-1)

        product = field(ops[0]) * field(ops[2])                            # u w_x
        product = torch.addcmul(product, field(ops[1]), field(ops[3]))     # + v w_y
        advection = torch.fft.fft(torch.fft.rfft(product, dim=-1)[..., :kept], dim=-2)
        out = torch.addcmul(f_hat, advection, negative_mask)
        return torch.nn.functional.pad(out, (0, w_hat.shape[-1] - kept)) if kept < w_hat.shape[-1] else out

    # -- diagnostics ------------------------------------------------------------------------
    def velocity(self, w: torch.Tensor, grid) -> tuple[torch.Tensor, torch.Tensor]:
        """The velocity ``(u, v)`` of the vorticity field ``w`` ``(*batch, N_y, N_x)``."""
        full = grid.fft(w)
        mu, mv = (m.to(full.device, full.dtype) for m in velocity_multipliers(grid))
        return grid.ifft(mu * full), grid.ifft(mv * full)

    def energy(self, w: torch.Tensor, grid) -> torch.Tensor:
        r"""Kinetic energy per area :math:`E = \tfrac12\langle|\mathbf u|^2\rangle`, ``(*batch,)``."""
        u, v = self.velocity(w, grid)
        return 0.5 * (u * u + v * v).flatten(-2).mean(-1)

    def dissipation(self, w: torch.Tensor, grid) -> torch.Tensor:
        r"""Dissipation per area :math:`D = \nu\langle|\nabla\mathbf u|^2\rangle = \nu\langle\omega^2\rangle`
        (equal on a periodic box), ``(*batch,)``."""
        return self.viscosity * (w * w).flatten(-2).mean(-1)

    def input_power(self, w: torch.Tensor, grid) -> torch.Tensor:
        r"""The body force's power per area :math:`I = \chi\langle u \sin(n y)\rangle`, ``(*batch,)``."""
        u, _ = self.velocity(w, grid)
        y = grid.points[..., 1].to(u)
        return self.amplitude * (u * torch.sin(self.n * y)).flatten(-2).mean(-1)

    def laminar_energy(self) -> float:
        r""":math:`E_L = U^2/4` with :math:`U = \chi/(\nu n^2 + \alpha)`."""
        return (self.amplitude / (self.viscosity * self.n**2 + self.drag)) ** 2 / 4

    def laminar_dissipation(self) -> float:
        r""":math:`D_L = \nu U^2 n^2 / 2`."""
        return self.viscosity * (self.amplitude / (self.viscosity * self.n**2 + self.drag)) ** 2 * self.n**2 / 2

    def enstrophy_spectrum(self, w: torch.Tensor, grid) -> torch.Tensor:
        r"""The enstrophy in each shell of lattice wavenumbers :math:`|n| \in [j - \tfrac12, j + \tfrac12)`,
        :math:`j = 0 .. N_x/2` (the shells beyond in the last), of :math:`\tfrac12\langle\omega^2\rangle`
        (summing to it), ``(*batch, N_x // 2 + 1)`` (:meth:`SpectralGrid.shell_power`)."""
        power = 0.5 * grid.shell_power(w)
        last = grid.sizes[0] // 2
        return torch.cat([power[..., :last], power[..., last:].sum(-1, keepdim=True)], -1)


def velocity_multipliers(grid) -> tuple[torch.Tensor, torch.Tensor]:
    r"""The Fourier multipliers from the vorticity to the velocity, :math:`\hat u = i k_y \hat\omega / |k|^2`
    and :math:`\hat v = -i k_x \hat\omega / |k|^2` (complex128, ``grid.spectral_shape``; 0 at the mean)."""
    k2 = grid.wavenumber_squared.clone()
    k2[0, 0] = 1.0
    inverse = 1.0 / k2   # psi_hat = omega_hat / |k|^2 (its mean mode unused: only grad psi is)
    return grid.derivative(1, 1) * inverse, -grid.derivative(1, 0) * inverse


class VelocityProbes:
    r"""A velocity component, or the speed :math:`|\mathbf u|`, of a vorticity field at points of the
    box (HydroGym's Kolmogorov env reads :math:`|\mathbf u|` at 8 x 8 probes). Each component is the
    exact spectral interpolant of :math:`u = \psi_y` or :math:`v = -\psi_x`: the linear map composed
    with the point evaluation, one matrix ``(N_y N_x, n)`` per component (the map's transpose applied
    to the evaluation's columns, its multiplier conjugated). Written here because no library maps a
    vorticity to velocity probes; ``component`` is ``"u"``, ``"v"`` or ``"speed"``.

    Examples:
        >>> from ks_torchrl.solver import SpectralGrid
        >>> grid = SpectralGrid((2 * math.pi, 2 * math.pi), (32, 32))
        >>> probes = VelocityProbes(grid, [[0.0, math.pi / 8], [1.0, 3 * math.pi / 8]], "u")
        >>> w = KolmogorovFlow(40.0, 4).laminar(grid)            # u = (Re / n^2) sin(4 y) = 2.5 sin(4 y)
        >>> [round(x, 10) for x in probes(w).tolist()]
        [2.5, -2.5]
    """

    def __init__(self, grid, positions, component: str = "speed"):
        if component not in ("u", "v", "speed"):
            raise ValueError(f"unknown velocity component {component!r}; valid: u, v, speed")
        if grid.ndim != 2:
            raise ValueError(f"velocity probes need a 2D grid, got a {grid.ndim}D one")
        self.grid, self.component = grid, component
        self.positions = check_positions(grid, positions, "sensor")
        evaluation = grid.evaluation_matrix(self.positions).T.reshape(-1, *grid.shape)   # (n, N_y, N_x)
        mats = [grid.ifft(m.conj().to(grid.device) * grid.fft(evaluation)).reshape(evaluation.shape[0], -1).T
                for m in velocity_multipliers(grid)]
        self.matrices = torch.stack(mats).to(grid.dtype)                                  # (2, N_y N_x, n)
        #: the matrix of a linear probe (``u`` or ``v``), as the linear controllers read ``sensors.matrix``
        self.matrix = None if component == "speed" else self.matrices[0 if component == "u" else 1]

    @property
    def n_sensors(self) -> int:
        return self.positions.shape[0]

    def __call__(self, w: torch.Tensor) -> torch.Tensor:
        flat = w.to(self.matrices.dtype).flatten(-2)
        if self.matrix is not None:
            return flat @ self.matrix
        u, v = flat @ self.matrices[0], flat @ self.matrices[1]
        return (u * u + v * v).sqrt()


__all__ = ["KolmogorovFlow", "VelocityProbes", "exponax_dealias_mask", "velocity_multipliers"]
