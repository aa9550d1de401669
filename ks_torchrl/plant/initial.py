"""Initial-condition samplers: zero-mean states drawn with the env's generator."""
from __future__ import annotations

import hashlib
import os
import tempfile
from functools import lru_cache
from pathlib import Path

import torch

from ..solver import SpectralSolver


class InitialCondition:
    """Base class: ``sample(n, generator) -> (n, N)`` float64 zero-mean states on the CPU (in a box,
    each state flat, ``(n, N_y N_x)``: the env reshapes it)."""

    def sample(self, n: int, generator: torch.Generator) -> torch.Tensor:  # pragma: no cover
        raise NotImplementedError


class FixedState(InitialCondition):
    """Always the given state (its mean removed)."""

    def __init__(self, state):
        state = torch.as_tensor(state, dtype=torch.float64).reshape(-1)
        self.state = state - state.mean()

    def sample(self, n, generator):
        return self.state.expand(n, -1).clone()


class StateList(InitialCondition):
    r"""The given states in order: ``sample(n)`` returns the next ``n`` rows, cycling after the last.

    ``states`` is an ``(m, N)`` array (one start a row, e.g. measured profiles or another
    solver's states); ``size`` checks ``N`` (the plant's grid size). A non-finite value, a shape
    other than ``(m, size)`` or an empty list is a ``ValueError`` naming it.

    The mean of each row is removed, as by :class:`FixedState`, except for rows that are already
    zero-mean to round-off (:math:`|\bar v| \le N \epsilon \max|v|`): those are kept bit for bit,
    so that the states of an attractor bank (zero-mean to round-off, and changed in their last
    bits by a second subtraction) give exactly the same runs when they are read back.
    ``sample`` ignores the generator: the order is the list's.

    Examples:
        >>> starts = StateList(torch.tensor([[1.0, -1.0, 0.0, 0.0], [0.0, 1.0, 0.0, -1.0], [2.0, 0.0, 0.0, 0.0]]))
        >>> starts.sample(2, None)
        tensor([[ 1., -1.,  0.,  0.],
                [ 0.,  1.,  0., -1.]], dtype=torch.float64)
        >>> starts.sample(2, None)     # the third row (mean removed), then the first again
        tensor([[ 1.5000, -0.5000, -0.5000, -0.5000],
                [ 1.0000, -1.0000,  0.0000,  0.0000]], dtype=torch.float64)
        >>> StateList(torch.zeros(5, 63), size=64)
        Traceback (most recent call last):
        ...
        ValueError: states must have shape (n, 64) (one start of the 64 grid values a row), got (5, 63)
    """

    def __init__(self, states, size: int | None = None):
        states = torch.as_tensor(states)
        expected = f"(n, {size})" if size is not None else "(n, N)"
        if states.dim() != 2 or states.shape[0] == 0 or states.shape[1] == 0 or (size is not None
                                                                                 and states.shape[1] != size):
            raise ValueError(f"states must have shape {expected} (one start of the "
                             f"{size if size is not None else 'N'} grid values a row), got {tuple(states.shape)}")
        if states.is_complex() or not (states.is_floating_point() or states.dtype in (
                torch.int8, torch.int16, torch.int32, torch.int64, torch.uint8)):
            raise ValueError(f"states must be real numbers, got dtype {states.dtype}")
        states = states.to(torch.float64)
        bad = ~torch.isfinite(states)
        if bool(bad.any()):
            row, col = torch.nonzero(bad)[0].tolist()
            raise ValueError(f"states must be finite: {int(bad.sum())} non-finite value(s), the first "
                             f"{float(states[row, col])} in row {row}, column {col}")
        mean = states.mean(-1, keepdim=True)
        roundoff = states.shape[-1] * torch.finfo(torch.float64).eps * states.abs().amax(-1, keepdim=True)
        self.states = torch.where(mean.abs() <= roundoff, states, states - mean)
        self.next = 0

    def __len__(self) -> int:
        return self.states.shape[0]

    def sample(self, n, generator=None):
        idx = (self.next + torch.arange(n)) % len(self)
        self.next = (self.next + n) % len(self)
        return self.states[idx].clone()


class PerturbedState(InitialCondition):
    r"""A state plus zero-mean Gaussian noise (the paper: E0 + white noise of order 1e-4).

    ``max_mode=None``: white noise with standard deviation ``amplitude`` per grid point.
    ``max_mode=m``: smooth noise in Fourier modes 1..m only, scaled so that each sample's RMS
    over the grid is exactly ``amplitude`` (a perturbation of known distance from the state).
    """

    def __init__(self, state, amplitude: float = 1e-4, max_mode: int | None = None):
        if not amplitude >= 0:
            raise ValueError(f"amplitude must be >= 0, got {amplitude!r}")
        self.shape = tuple(torch.as_tensor(state).shape)   # a box's (N_y, N_x): noise smooth in both
        self.base = FixedState(state)
        self.amplitude = float(amplitude)
        self.max_mode = max_mode

    def sample(self, n, generator):
        if len(self.shape) > 1:
            return self._sample_box(n, generator)
        size = self.base.state.shape[-1]
        noise = torch.randn(n, size, dtype=torch.float64, generator=generator)
        if self.max_mode is not None:
            spec = torch.fft.rfft(noise, dim=-1)
            spec[..., 0] = 0
            spec[..., self.max_mode + 1:] = 0
            noise = torch.fft.irfft(spec, n=size, dim=-1)
            noise = noise / noise.pow(2).mean(-1, keepdim=True).sqrt()
        noise = noise - noise.mean(-1, keepdim=True)
        return self.base.sample(n, generator) + self.amplitude * noise

    def _sample_box(self, n, generator):
        """A state in a box ``(N_y, N_x)``: the same noise, smooth in the Fourier modes with
        ``|k_x|, |k_y| <= max_mode`` (integer indices, the mean excluded)."""
        shape = self.shape
        dims = tuple(range(-len(shape), 0))
        noise = torch.randn(n, *shape, dtype=torch.float64, generator=generator)
        if self.max_mode is not None:
            spec = torch.fft.rfftn(noise, dim=dims)
            keep = torch.ones(spec.shape[1:], dtype=torch.bool)
            for axis, size in enumerate(shape):
                last = axis == len(shape) - 1
                k = torch.fft.rfftfreq(size, 1.0 / size) if last else torch.fft.fftfreq(size, 1.0 / size)
                view = [1] * len(shape)
                view[axis] = -1
                keep &= (k.abs() <= self.max_mode).reshape(view)
            keep[(0,) * len(shape)] = False
            noise = torch.fft.irfftn(spec * keep, s=shape, dim=dims)
        noise = noise - noise.mean(dims, keepdim=True)
        noise = noise / noise.pow(2).mean(dims, keepdim=True).sqrt()
        return self.base.sample(n, generator) + self.amplitude * noise.reshape(n, -1)


class Mixture(InitialCondition):
    """Each plant draws from component ``i`` with probability ``weights[i]`` (e.g. a curriculum:
    mostly attractor states, some near the target)."""

    def __init__(self, components, weights):
        if len(components) != len(weights) or not components:
            raise ValueError("components and weights must be non-empty and of equal length")
        w = torch.as_tensor(weights, dtype=torch.float64)
        if torch.any(w < 0) or float(w.sum()) <= 0:
            raise ValueError(f"weights must be non-negative with a positive sum, got {list(weights)}")
        self.components = list(components)
        self.weights = w / w.sum()

    def sample(self, n, generator):
        which = torch.multinomial(self.weights, n, replacement=True, generator=generator)
        out = None
        for i, comp in enumerate(self.components):
            idx = torch.nonzero(which == i).reshape(-1)
            if idx.numel():
                part = comp.sample(idx.numel(), generator)
                out = torch.empty(n, part.shape[-1], dtype=torch.float64) if out is None else out
                out[idx] = part
        return out


def _settle(solver, seed, n_trajectories, t_transient, t_sample, every, amplitude=0.5) -> torch.Tensor:
    """States of ``n_trajectories`` free runs from random zero-mean states, every ``every`` after ``t_transient``."""
    grid = solver.grid
    gen = torch.Generator().manual_seed(seed)
    v = amplitude * torch.randn(n_trajectories, *grid.shape, dtype=torch.float64, generator=gen)
    mean = v.mean(-1, keepdim=True) if grid.ndim == 1 else v.mean(grid.dims, keepdim=True)
    v = solver.advance((v - mean).to(solver.device), int(round(t_transient / solver.dt)))
    steps = int(round(every / solver.dt))
    states = [v]
    for _ in range(int(t_sample / every) - 1):
        v = solver.advance(v, steps)
        states.append(v)
    bank = torch.cat(states).to(torch.float64).cpu().reshape(-1, grid.n_points)   # flat rows in a box
    return bank - bank.mean(-1, keepdim=True)


def bank_cache_dir() -> Path | None:
    """Where attractor banks are kept between processes: ``$KS_TORCHRL_CACHE`` (``off``: nowhere),
    else ``$XDG_CACHE_HOME/ks_torchrl`` or ``~/.cache/ks_torchrl``."""
    where = os.environ.get("KS_TORCHRL_CACHE", "")
    if where.lower() in ("off", "0", "none"):
        return None
    if where:
        return Path(where)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ks_torchrl"


def _solver_fingerprint() -> str:
    """A digest of the solver's source and torch's version: a bank cached by other code is not reused."""
    digest = hashlib.sha256(torch.__version__.encode())
    for path in sorted(Path(__file__).resolve().parents[1].joinpath("solver").glob("*.py")):
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


@lru_cache(maxsize=8)
def _attractor_bank(L, N, dt, scheme, seed, n_trajectories, t_transient, t_sample, every):
    """The bank of :class:`AttractorBank`, kept in the process and on disk (:func:`bank_cache_dir`).

    Every process of a run (the trainer, each collector worker, each evaluation) needs the same
    banks, and each takes about a second of solver time to settle. The file holds the one tensor
    (read with ``weights_only=True``) under a name from the bank's parameters and the solver's
    fingerprint; it is written atomically, and one that cannot be read or written is recomputed.
    """
    key = (L, N, dt, scheme, seed, n_trajectories, t_transient, t_sample, every)
    return cached_bank(key, N, lambda: _settle(SpectralSolver(L=L, N=N, dt=dt, scheme=scheme), seed, n_trajectories,
                                                t_transient, t_sample, every))


def cached_bank(key, width: int, compute) -> torch.Tensor:
    """The float64 bank ``(n, width)`` of ``key`` from the disk cache (:func:`bank_cache_dir`), or
    ``compute()`` written there atomically (a file that cannot be read or written is recomputed)."""
    folder = bank_cache_dir()
    path = None
    if folder is not None:
        name = hashlib.sha256(repr((key, _solver_fingerprint())).encode()).hexdigest()[:24]
        path = folder / "banks" / f"{name}.pt"
        try:
            bank = torch.load(path, map_location="cpu", weights_only=True)
            if isinstance(bank, torch.Tensor) and bank.dtype == torch.float64 and bank.shape[-1] == width:
                return bank
        except Exception:   # absent, truncated or foreign: compute it
            pass
    bank = compute()
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
            with os.fdopen(fd, "wb") as fh:
                torch.save(bank, fh)
            os.replace(tmp, path)
        except OSError:   # a read-only or full cache: the bank still serves this process
            pass
    return bank


class AttractorBank(InitialCondition):
    """States on the chaotic attractor: a bank from uncontrolled runs, drawn uniformly.

    The bank is ``n_trajectories`` runs from random states, each sampled every ``every`` time
    units over ``t_sample`` after a transient ``t_transient`` (default 32 x 30 = 960 states,
    generated in about a second, then kept in the process and on disk: :func:`_attractor_bank`). Different ``seed`` values give
    disjoint banks (different runs): training uses seed 0, evaluation seed 1.
    """

    def __init__(self, L: float = 22.0, N: int = 64, dt: float = 0.05, scheme: str = "sirk3",
                 seed: int = 0, n_trajectories: int = 32, t_transient: float = 100.0,
                 t_sample: float = 150.0, every: float = 5.0):
        self.key = (float(L), int(N), float(dt), scheme, int(seed), int(n_trajectories),
                    float(t_transient), float(t_sample), float(every))

    @property
    def bank(self) -> torch.Tensor:
        return _attractor_bank(*self.key)

    def sample(self, n, generator):
        bank = self.bank
        idx = torch.randint(0, bank.shape[0], (n,), generator=generator)
        return bank[idx].clone()


class SettledStates(InitialCondition):
    """States of any solver after a transient: a bank from uncontrolled runs, drawn uniformly.

    The generic form of :class:`AttractorBank`: ``n_trajectories`` runs of ``solver`` from
    random zero-mean states of RMS ``amplitude``, each sampled every ``every`` time units over
    ``t_sample`` after ``t_transient``. Built on first use and kept by the instance; different
    ``seed`` values give different runs.

    Examples:
        >>> from ks_torchrl.solver import SpectralSolver, Burgers
        >>> bank = SettledStates(SpectralSolver(Burgers(0.1), L=6.28, N=32, dt=0.05), seed=1,
        ...                      n_trajectories=2, t_transient=1.0, t_sample=2.0, every=1.0)
        >>> bank.sample(3, torch.Generator().manual_seed(0)).shape
        torch.Size([3, 32])
    """

    def __init__(self, solver, seed: int = 0, n_trajectories: int = 32, t_transient: float = 50.0,
                 t_sample: float = 100.0, every: float = 5.0, amplitude: float = 0.5):
        if not (t_sample >= every > 0 and t_transient >= 0):
            raise ValueError(f"need t_sample >= every > 0 and t_transient >= 0, got {t_sample!r}, {every!r}, "
                             f"{t_transient!r}")
        self.solver, self.seed, self.n_trajectories = solver, int(seed), int(n_trajectories)
        self.t_transient, self.t_sample, self.every, self.amplitude = t_transient, t_sample, every, amplitude
        self._bank = None

    @property
    def bank(self) -> torch.Tensor:
        if self._bank is None:
            self._bank = _settle(self.solver, self.seed, self.n_trajectories, self.t_transient, self.t_sample,
                                 self.every, self.amplitude)
        return self._bank

    def sample(self, n, generator):
        idx = torch.randint(0, self.bank.shape[0], (n,), generator=generator)
        return self.bank[idx].clone()
