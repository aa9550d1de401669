"""Periodic Fourier grid: collocation points, wavenumbers and spectral multipliers."""
from __future__ import annotations

import math

import torch


class SpectralGrid:
    r"""Uniform periodic grid of ``N`` points on ``[0, L)`` and its real-FFT wavenumbers.

    A field :math:`v(x) = \sum_n \hat v_n e^{i q_n x}` with :math:`q_n = 2\pi n / L` is held
    either as its ``N`` point values (``physical``, shape ``(*batch, N)``) or as the
    ``N // 2 + 1`` coefficients of :func:`torch.fft.rfft` (``spectral``).

    Spectral multipliers (diagonal operators such as :math:`\partial_x \to i q`) are complex
    tensors of shape ``(N // 2 + 1,)``. The Nyquist mode of an even ``N`` has no sign, so
    odd-order multipliers are zeroed there (:meth:`derivative`).

    Examples:
        >>> grid = SpectralGrid(L=22.0, N=64)
        >>> grid.x.shape, grid.q.shape
        (torch.Size([64]), torch.Size([33]))
    """

    def __init__(self, L: float = 22.0, N: int = 64, dtype=torch.float64, device=None):
        if not (isinstance(N, int) and N >= 4 and N % 2 == 0):
            raise ValueError(f"N must be an even integer >= 4, got {N!r}")
        if not (L > 0 and math.isfinite(L)):
            raise ValueError(f"L must be a positive finite length, got {L!r}")
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype!r}")
        self.L = float(L)
        self.N = N
        self.dtype = dtype
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.complex_dtype = torch.complex64 if dtype == torch.float32 else torch.complex128
        self.n_modes = N // 2 + 1
        # Built in float64 and cast, so float32 grids carry correctly rounded values.
        self.x = (torch.arange(N, dtype=torch.float64) * (L / N)).to(self.device, dtype)
        self.q = (2 * math.pi / L * torch.arange(self.n_modes, dtype=torch.float64)).to(self.device)
        self.dx = L / N

    # -- multipliers (float64/complex128, cast by the user of the multiplier) ----------------
    def derivative(self, order: int = 1) -> torch.Tensor:
        r"""Multiplier of :math:`\partial_x^{order}`, i.e. :math:`(i q)^{order}` (Nyquist zeroed if odd)."""
        m = (1j * self.q.to(torch.complex128)) ** order
        if order % 2 == 1:
            m[-1] = 0.0
        return m

    def dealias_mask(self, fraction: float = 2.0 / 3.0) -> torch.Tensor:
        """1 for modes ``|n| < fraction * N / 2`` and 0 above (Orszag's 2/3 rule by default)."""
        n = torch.arange(self.n_modes, device=self.device)
        return (n < fraction * self.N / 2).to(torch.complex128)

    def evaluate(self, v: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        r"""Exact value of the trigonometric interpolant of ``v`` at arbitrary ``positions``.

        :math:`v(x) = \frac1N \sum_n c_n \hat v_n e^{i q_n x}` summed over the real-FFT modes,
        with weight 1 for the mean and Nyquist modes and 2 (real part) for the others.
        Positions need not be grid points.
        """
        positions = torch.as_tensor(positions, dtype=torch.float64, device=self.device)
        basis = self.evaluation_matrix(positions).to(v.dtype)
        return v @ basis

    def evaluation_matrix(self, positions: torch.Tensor) -> torch.Tensor:
        """Real matrix ``M`` (N, n_points) with ``v @ M`` = interpolant of ``v`` at ``positions``."""
        positions = torch.as_tensor(positions, dtype=torch.float64, device=self.device)
        eye = torch.eye(self.N, dtype=torch.float64, device=self.device)
        coeffs = torch.fft.rfft(eye, dim=-1)  # (N, n_modes): spectrum of each unit vector
        weights = torch.full((self.n_modes,), 2.0, dtype=torch.float64, device=self.device)
        weights[0] = 1.0
        weights[-1] = 1.0
        phase = torch.exp(1j * self.q[:, None] * positions[None, :])  # (n_modes, n_points)
        return ((coeffs * weights) @ phase).real / self.N

    def operator_matrix(self, multiplier: torch.Tensor) -> torch.Tensor:
        """Dense real matrix ``M`` (N, N) with ``v @ M`` equal to applying ``multiplier`` to ``v``."""
        eye = torch.eye(self.N, dtype=torch.float64, device=self.device)
        return torch.fft.irfft(multiplier.to(self.device) * torch.fft.rfft(eye, dim=-1), n=self.N, dim=-1)

    def mean(self, v: torch.Tensor) -> torch.Tensor:
        return v.mean(dim=-1)

    def energy(self, v: torch.Tensor) -> torch.Tensor:
        r"""Energy :math:`E = \frac1L\int_0^L \tfrac12 v^2\,dx`, exact for the interpolant."""
        return 0.5 * (v * v).mean(dim=-1)


#: Grid points per unit length of the recipes' grids: the paper's N = 64 at L = 22.
POINTS_PER_LENGTH = 64 / 22


def grid_points(L: float, density: float = POINTS_PER_LENGTH) -> int:
    """The grid of a domain of length ``L``: the smallest even ``N >= density * L`` whose prime
    factors are 2, 3 and 5 (fast FFT sizes). At ``L = 22`` it is the paper's 64.

    Examples:
        >>> [grid_points(L) for L in (22, 88, 200, 500)]
        [64, 256, 600, 1458]
    """
    if not L > 0:
        raise ValueError(f"L must be positive, got {L!r}")
    n = max(8, int(-(-(density * L - 1e-9) // 1)))
    while True:
        if n % 2 == 0:
            m = n
            for p in (2, 3, 5):
                while m % p == 0:
                    m //= p
            if m == 1:
                return n
        n += 1

