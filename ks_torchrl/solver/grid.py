"""Periodic Fourier grid: collocation points, wavenumbers and spectral multipliers."""
from __future__ import annotations

import math

import torch


class SpectralGrid:
    r"""Uniform periodic grid on a line ``[0, L)`` or a box ``[0, L_x) x [0, L_y)`` and its real-FFT wavenumbers.

    **One dimension** (``L`` a number, ``N`` an integer): a field :math:`v(x) = \sum_n \hat v_n
    e^{i q_n x}` with :math:`q_n = 2\pi n / L` is held either as its ``N`` point values
    (``physical``, shape ``(*batch, N)``) or as the ``N // 2 + 1`` coefficients of
    :func:`torch.fft.rfft` (``spectral``). ``L``, ``N``, ``x`` and ``q`` are the line's.

    **Two dimensions** (``L=(L_x, L_y)``, ``N=(N_x, N_y)``, given in the order of the coordinates):
    a field is held as its point values of shape ``(*batch, N_y, N_x)`` (``y`` the second-to-last
    axis, ``x`` the last, as in one dimension) or as :func:`torch.fft.rfftn` over the last two axes,
    shape ``(*batch, N_y, N_x // 2 + 1)``. ``L`` and ``N`` are then the tuples, ``x`` and ``q``
    the x axis's, and :attr:`wavenumbers` holds ``(k_x, k_y)``, each broadcastable to
    :attr:`spectral_shape`. One code serves both: every operator here is written over the
    ``d``-dimensional lattice (:attr:`ndim`), as exponax sets ``num_spatial_dims`` on every stepper.

    Spectral multipliers (diagonal operators such as :math:`\partial_x \to i k_x`) are complex
    tensors of shape :attr:`spectral_shape`. The Nyquist mode of an even ``N`` has no sign, so
    odd-order multipliers are zeroed there (:meth:`derivative`).

    Examples:
        >>> grid = SpectralGrid(L=22.0, N=64)
        >>> grid.x.shape, grid.q.shape, grid.shape, grid.ndim
        (torch.Size([64]), torch.Size([33]), (64,), 1)
        >>> box = SpectralGrid(L=(4 * math.pi, 2 * math.pi), N=(128, 64))
        >>> box.shape, box.spectral_shape, box.points.shape
        ((64, 128), (64, 65), torch.Size([64, 128, 2]))
    """

    def __init__(self, L: float | tuple = 22.0, N: int | tuple = 64, dtype=torch.float64, device=None):
        lengths = tuple(L) if isinstance(L, (tuple, list)) else (L,)
        sizes = tuple(N) if isinstance(N, (tuple, list)) else (N,)
        if len(lengths) not in (1, 2) or len(sizes) != len(lengths):
            raise ValueError(f"L and N must both be numbers or both pairs (x, y), got L={L!r}, N={N!r}")
        for n in sizes:
            if not (isinstance(n, int) and not isinstance(n, bool) and n >= 4 and n % 2 == 0):
                raise ValueError(f"N must be an even integer >= 4, got {n!r}")
        for length in lengths:
            if not (length > 0 and math.isfinite(length)):
                raise ValueError(f"L must be a positive finite length, got {length!r}")
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype!r}")
        self.ndim = len(sizes)
        self.lengths = tuple(float(length) for length in lengths)
        self.sizes = sizes
        self.L = self.lengths[0] if self.ndim == 1 else self.lengths
        self.N = sizes[0] if self.ndim == 1 else sizes
        self.dtype = dtype
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.complex_dtype = torch.complex64 if dtype == torch.float32 else torch.complex128
        #: the physical array's shape (``y`` before ``x``) and the spectral one (the last axis halved)
        self.shape = tuple(reversed(sizes))
        self.spectral_shape = self.shape[:-1] + (self.shape[-1] // 2 + 1,)
        self.dims = tuple(range(-self.ndim, 0))
        self.n_points = math.prod(sizes)
        self.n_modes = self.spectral_shape[-1] if self.ndim == 1 else math.prod(self.spectral_shape)
        # Built in float64 and cast, so float32 grids carry correctly rounded values.
        Lx, Nx = self.lengths[0], sizes[0]
        self.x = (torch.arange(Nx, dtype=torch.float64) * (Lx / Nx)).to(self.device, dtype)
        self.q = (2 * math.pi / Lx * torch.arange(Nx // 2 + 1, dtype=torch.float64)).to(self.device)
        self.dx = Lx / Nx
        #: the spacing along each coordinate (x first)
        self.spacing = tuple(length / n for length, n in zip(self.lengths, sizes))
        if self.ndim == 1:
            self.wavenumbers = (self.q,)
        else:
            Ly, Ny = self.lengths[1], sizes[1]
            ky = 2 * math.pi / Ly * torch.fft.fftfreq(Ny, 1.0 / Ny, dtype=torch.float64)
            self.y = (torch.arange(Ny, dtype=torch.float64) * (Ly / Ny)).to(self.device, dtype)
            self.wavenumbers = (self.q[None, :], ky[:, None].to(self.device))

    # -- the physical points and the transforms ----------------------------------------------
    @property
    def points(self) -> torch.Tensor:
        """The coordinates of every grid point, float64, ``(*shape, ndim)`` (x first on the last axis)."""
        if self.ndim == 1:
            return self.x.to(torch.float64)[:, None]
        yy, xx = torch.meshgrid(self.y.to(torch.float64), self.x.to(torch.float64), indexing="ij")
        return torch.stack([xx, yy], -1)

    def fft(self, v: torch.Tensor) -> torch.Tensor:
        """The real FFT of point values ``(*batch, *shape)`` over the grid's axes."""
        if self.ndim == 1:
            return torch.fft.rfft(v, dim=-1)
        return torch.fft.rfftn(v, dim=self.dims)

    def ifft(self, v_hat: torch.Tensor) -> torch.Tensor:
        """Point values from real-FFT coefficients ``(*batch, *spectral_shape)`` (:meth:`fft`'s inverse)."""
        if self.ndim == 1:
            return torch.fft.irfft(v_hat, n=self.N, dim=-1)
        return torch.fft.irfftn(v_hat, s=self.shape, dim=self.dims)

    @property
    def mean_index(self) -> tuple:
        """The index of the mean mode in a spectral tensor ``(*batch, *spectral_shape)``."""
        return (Ellipsis,) + (0,) * self.ndim

    @property
    def wavenumber_squared(self) -> torch.Tensor:
        r""":math:`|k|^2` on the spectral lattice, float64, :attr:`spectral_shape` (the symbol of :math:`-\Delta`)."""
        return sum(k**2 for k in self.wavenumbers).expand(self.spectral_shape)

    @property
    def wavenumber_norm(self) -> torch.Tensor:
        """:math:`|k|` on the spectral lattice, float64, :attr:`spectral_shape`."""
        return self.wavenumber_squared.sqrt()

    def shell_power(self, v: torch.Tensor) -> torch.Tensor:
        r"""The mean square of the field ``v`` ``(*batch, *shape)`` in each shell of lattice wavenumbers
        :math:`|n| \in [j - \tfrac12, j + \tfrac12)`, :math:`j = 0, 1, \dots` (on the :math:`2\pi` box,
        :math:`|k|`), ``(*batch, n_shells)``: the shells sum to :math:`\langle v^2\rangle` (Parseval)."""
        v_hat = self.fft(v)
        weight = torch.full(self.spectral_shape, 2.0, dtype=torch.float64, device=v.device)
        weight[..., 0] = 1.0
        weight[..., -1] = 1.0   # the Nyquist column of an even N_x
        power = weight * v_hat.abs() ** 2 / self.n_points**2
        index = [torch.arange(n // 2 + 1, dtype=torch.float64) if axis == 0 else torch.fft.fftfreq(n, 1.0 / n,
                 dtype=torch.float64) for axis, n in enumerate(self.sizes)]
        norm = sum(i.reshape((-1,) + (1,) * axis) ** 2 for axis, i in enumerate(index)).sqrt()   # y rows, x columns
        shells = norm.round().long().to(v.device).reshape(-1)
        out = torch.zeros(*power.shape[:-self.ndim], int(shells.max()) + 1, dtype=power.dtype, device=v.device)
        return out.index_add_(-1, shells, power.flatten(-self.ndim))

    # -- multipliers (float64/complex128, cast by the user of the multiplier) ----------------
    def derivative(self, order: int = 1, axis: int = 0) -> torch.Tensor:
        r"""Multiplier of :math:`\partial^{order}` along coordinate ``axis`` (0 is x, 1 is y), i.e.
        :math:`(i k)^{order}` (its Nyquist mode zeroed if the order is odd)."""
        if self.ndim == 1:
            m = (1j * self.q.to(torch.complex128)) ** order
            if order % 2 == 1:
                m[-1] = 0.0
            return m
        k = self.wavenumbers[axis].to(torch.complex128).clone()
        if order % 2 == 1:   # the Nyquist row (y) or column (x) has no sign
            k[(slice(None), -1) if axis == 0 else (self.sizes[1] // 2, slice(None))] = 0.0
        return ((1j * k) ** order).expand(self.spectral_shape).clone()

    def dealias_mask(self, fraction: float = 2.0 / 3.0) -> torch.Tensor:
        """1 for modes ``|n| < fraction * N / 2`` along every axis and 0 above (Orszag's 2/3 rule by default)."""
        if self.ndim == 1:
            n = torch.arange(self.n_modes, device=self.device)
            return (n < fraction * self.N / 2).to(torch.complex128)
        Nx, Ny = self.sizes
        nx = torch.arange(Nx // 2 + 1, device=self.device)[None, :]
        ny = torch.fft.fftfreq(Ny, 1.0 / Ny, device=self.device).abs()[:, None]
        return ((nx < fraction * Nx / 2) & (ny < fraction * Ny / 2)).to(torch.complex128)

    def evaluate(self, v: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        r"""Exact value of the trigonometric interpolant of ``v`` at arbitrary ``positions``.

        :math:`v(x) = \frac1N \sum_n c_n \hat v_n e^{i q_n x}` summed over the real-FFT modes,
        with weight 1 for the mean and Nyquist modes and 2 (real part) for the others; in two
        dimensions the tensor product of the two axes' interpolants. Positions need not be grid
        points: ``(n_points,)`` on a line, ``(n_points, 2)`` (x, y) in a box.
        """
        basis = self.evaluation_matrix(positions).to(v.dtype)
        return v.flatten(-self.ndim) @ basis

    def evaluation_matrix(self, positions: torch.Tensor) -> torch.Tensor:
        """Real matrix ``M`` ``(n_points_of_grid, n_positions)`` with ``v.flatten(-ndim) @ M`` the
        interpolant of ``v`` at ``positions`` (:meth:`evaluate`)."""
        positions = torch.as_tensor(positions, dtype=torch.float64, device=self.device)
        if self.ndim == 1:
            return _line_evaluation(self.N, self.q, positions.reshape(-1), self.device)
        if positions.dim() != 2 or positions.shape[-1] != 2:
            raise ValueError(f"positions in a box must have shape (n, 2), got {tuple(positions.shape)}")
        (Nx, Ny), (Lx, Ly) = self.sizes, self.lengths
        qy = 2 * math.pi / Ly * torch.arange(Ny // 2 + 1, dtype=torch.float64, device=self.device)
        mx = _line_evaluation(Nx, self.q, positions[:, 0], self.device)   # (Nx, P)
        my = _line_evaluation(Ny, qy, positions[:, 1], self.device)       # (Ny, P)
        return (my[:, None, :] * mx[None, :, :]).reshape(Ny * Nx, -1)

    def operator_matrix(self, multiplier: torch.Tensor) -> torch.Tensor:
        """Dense real matrix ``M`` (P, P), ``P`` the grid's points, with ``v.flatten(-ndim) @ M``
        equal to applying ``multiplier`` to ``v``."""
        eye = torch.eye(self.n_points, dtype=torch.float64, device=self.device).reshape(-1, *self.shape)
        return self.ifft(multiplier.to(self.device) * self.fft(eye)).reshape(self.n_points, self.n_points)

    def mean(self, v: torch.Tensor) -> torch.Tensor:
        return v.flatten(-self.ndim).mean(dim=-1)

    def energy(self, v: torch.Tensor) -> torch.Tensor:
        r"""Energy :math:`E = \frac1{|\Omega|}\int_\Omega \tfrac12 v^2\,dx`, exact for the interpolant."""
        return 0.5 * (v * v).flatten(-self.ndim).mean(dim=-1)

    def wrapped_offsets(self, positions: torch.Tensor) -> torch.Tensor:
        """Offsets ``(*shape, n, ndim)`` from each of ``n`` ``positions`` to every grid point, wrapped
        around the period into ``[-L/2, L/2)`` along each coordinate (float64)."""
        positions = torch.as_tensor(positions, dtype=torch.float64).reshape(-1, self.ndim).cpu()
        lengths = torch.tensor(self.lengths, dtype=torch.float64)
        d = self.points.cpu()[..., None, :] - positions
        return torch.remainder(d + lengths / 2, lengths) - lengths / 2


def _line_evaluation(n: int, q: torch.Tensor, positions: torch.Tensor, device) -> torch.Tensor:
    """The 1D trigonometric interpolation matrix ``(n, n_positions)`` of :meth:`SpectralGrid.evaluation_matrix`."""
    eye = torch.eye(n, dtype=torch.float64, device=device)
    coeffs = torch.fft.rfft(eye, dim=-1)  # (N, n_modes): spectrum of each unit vector
    weights = torch.full((n // 2 + 1,), 2.0, dtype=torch.float64, device=device)
    weights[0] = 1.0
    weights[-1] = 1.0
    phase = torch.exp(1j * q[:, None] * positions[None, :])  # (n_modes, n_points)
    return ((coeffs * weights) @ phase).real / n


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

