"""Invariant solutions of KS at L = 22 (and tiled at L = 22 m): search, canonical phase, shipped data, report.

The shipped file ``data/solutions_L22_N64.npz`` holds E1, E2, E3 (equilibria) and TW1, TW2
(traveling waves). It is regenerated from scratch by ``ks-torchrl solutions --regenerate``
(or ``make solutions``): a long uncontrolled run from a random state, Newton's method
(:mod:`ks_torchrl.solver.newton`) started from every sample of it, with and without a speed
unknown, and the converged solutions named by their published energies (equilibria) and
speeds (traveling waves, TW1 the faster).
"""
from __future__ import annotations

import functools
from importlib import resources
from pathlib import Path

import numpy as np
import torch

from .solver import SpectralSolver, ks_solver
from .newton import leading_eigenvalues, newton_solve, residual_norm

SHIPPED = "solutions_L22_N64.npz"
NAMES = ("E1", "E2", "E3", "TW1", "TW2")
#: Published energies E = (1/L) \int v^2/2 dx of the equilibria at L = 22.
PUBLISHED_ENERGY = {"E1": 0.2609, "E2": 0.4382, "E3": 1.5876}


def energy(v) -> float:
    v = np.asarray(v, dtype=np.float64)
    return float(0.5 * np.mean(v**2))


def shift(v: np.ndarray, s: float, L: float) -> np.ndarray:
    """Exact periodic translation ``v(x - s)`` by Fourier phase shift."""
    v_hat = np.fft.rfft(v)
    q = 2 * np.pi / L * np.arange(v_hat.shape[-1])
    return np.fft.irfft(v_hat * np.exp(-1j * q * s), n=v.shape[-1])


def canonical_phase(v: np.ndarray, L: float) -> np.ndarray:
    r"""Translate ``v`` so its dominant Fourier mode is :math:`+|c|\sin(q_n x)`, choosing among the
    equivalent shifts the one closest to odd symmetry :math:`v(-x) = -v(x)` (which E1, E2, E3 have)."""
    v_hat = np.fft.rfft(v)
    n = int(np.argmax(np.abs(v_hat[1:-1]))) + 1
    q = 2 * np.pi / L * n
    base = (np.angle(v_hat[n]) + np.pi / 2) / q
    best, best_err = None, np.inf
    for m in range(n):
        cand = shift(v, base + m * 2 * np.pi / q, L)
        err = float(np.sum(np.fft.rfft(cand).real[1:] ** 2))
        if err < best_err - 1e-12:
            best, best_err = cand, err
    return best


def search(solver: SpectralSolver | None = None, t_max: float = 3000.0, seed: int = 0,
           log=print) -> dict:
    """Find E1, E2, E3, TW1, TW2 from scratch; returns ``{name: (v, speed, residual)}``."""
    solver = solver or ks_solver()
    L, n = solver.grid.L, solver.grid.N
    gen = torch.Generator().manual_seed(seed)
    v = 0.1 * torch.randn(n, dtype=torch.float64, generator=gen)
    v = solver.advance(v - v.mean(), int(100 / solver.dt))
    d1 = solver.grid.derivative(1)
    equilibria, waves = {}, {}
    every = int(round(5.0 / solver.dt))
    for k in range(int(t_max / 5.0)):
        v = solver.advance(v, every)
        r = solver.rhs(v)
        v_x = torch.fft.irfft(d1 * torch.fft.rfft(v), n=n)
        c_guess = -float(torch.dot(r, v_x) / torch.dot(v_x, v_x))
        for speed0 in (None, c_guess):
            sol = newton_solve(solver, v, speed0, tol=1e-11, max_iter=40)
            if not sol.converged or energy(sol.v) < 1e-6:
                continue
            key = (round(energy(sol.v), 3), round(abs(sol.speed), 3))
            store = waves if abs(sol.speed) > 1e-6 else equilibria
            if key not in store:
                store[key] = sol
                log(f"t={5 * (k + 1):6.0f}: found E={key[0]:.4f} |c|={key[1]:.4f} residual={sol.residual:.1e}")
        named = _name(equilibria, waves)
        if all(name in named for name in NAMES):
            break
    named = _name(equilibria, waves)
    missing = [name for name in NAMES if name not in named]
    if missing:
        raise RuntimeError(f"search did not find {missing} within t_max={t_max}")
    out = {}
    for name, sol in named.items():
        # The shift is exact but for the sign-less Nyquist mode: polish in place once more
        # (the phase condition pins the new position).
        polished = newton_solve(solver, canonical_phase(sol.v, L), sol.speed if name.startswith("TW") else None,
                                tol=1e-11, max_iter=10)
        out[name] = (polished.v, polished.speed, polished.residual)
    return out


def _name(equilibria: dict, waves: dict) -> dict:
    named = {}
    for name, e_pub in PUBLISHED_ENERGY.items():
        for (e, _), sol in equilibria.items():
            if abs(e - e_pub) < 2e-3:
                named[name] = sol
    speeds = sorted({round(abs(s.speed), 3): s for s in waves.values()}.items(), reverse=True)
    if len(speeds) >= 2:
        named["TW1"], named["TW2"] = speeds[0][1], speeds[1][1]
    return named


def save(found: dict, path: Path, solver: SpectralSolver) -> None:
    names = list(NAMES)
    np.savez(path, names=np.array(names), states=np.stack([found[n][0] for n in names]),
             speeds=np.array([found[n][1] for n in names]), L=solver.grid.L, N=solver.grid.N,
             command="ks-torchrl solutions --regenerate")


def resample(v: np.ndarray, n: int) -> np.ndarray:
    """Spectral interpolation of ``v`` onto ``n`` points (exact for band-limited fields)."""
    m = v.shape[-1]
    if n == m:
        return v.copy()
    v_hat = np.fft.rfft(v) / m
    out = np.zeros(n // 2 + 1, dtype=complex)
    k = min(len(v_hat), len(out)) - 1
    out[:k] = v_hat[:k]
    return np.fft.irfft(out * n, n=n)


#: The period of the shipped solutions; a domain of ``m`` such periods has them tiled ``m`` times.
PERIOD = 22.0


def tile(v: np.ndarray, copies: int, n: int) -> np.ndarray:
    """``copies`` periods of the field ``v`` side by side on ``n`` points (spectral: mode ``k`` of
    ``v`` is mode ``copies * k`` of the tiled field; modes that do not fit are cut, as
    :func:`resample` cuts them).

    Examples:
        >>> x = np.arange(64) * 22.0 / 64
        >>> tiled = tile(np.sin(2 * np.pi * x / 22.0), 4, 256)
        >>> bool(np.allclose(tiled, np.sin(2 * np.pi * np.arange(256) * 88.0 / 256 / 22.0)))
        True
    """
    if not (isinstance(copies, int) and copies >= 1):
        raise ValueError(f"copies must be a positive integer, got {copies!r}")
    m = v.shape[-1]
    v_hat = np.fft.rfft(v) / m
    out = np.zeros(n // 2 + 1, dtype=complex)
    k = min(len(v_hat) - 1, (len(out) - 2) // copies + 1)   # the source's Nyquist mode left out
    out[: copies * k : copies] = v_hat[:k]
    return np.fft.irfft(out * n, n=n)


def periods(L: float) -> int:
    """How many periods of the shipped solutions ``L`` holds; a ``ValueError`` where it is no
    whole multiple of 22 (only ``E0`` exists at every ``L``)."""
    m = round(L / PERIOD)
    if m < 1 or abs(L - m * PERIOD) > 1e-9 * max(1.0, L):
        raise ValueError(f"L={L!r} is not a multiple of {PERIOD:g}: the shipped solutions E1-E3 tile only "
                         f"L = 22 m (22, 44, 88, ...); E0 exists at every L")
    return m


@functools.lru_cache(maxsize=16)
def _tiled(L: float, N: int) -> dict:
    """The shipped solutions tiled to ``L = 22 m`` on ``N`` points and polished there by Newton's
    method (residual below 1e-10 on this grid; a traveling wave keeps its speed as an unknown)."""
    m = periods(L)
    shipped = load(PERIOD, 64)
    solver = ks_solver(L=float(L), N=int(N))
    out = {"E0": (np.zeros(N), 0.0)}
    for name, (v, c) in shipped.items():
        if name == "E0":
            continue
        sol = newton_solve(solver, tile(v, m, N), c if name.startswith("TW") else None, tol=1e-11, max_iter=20)
        if not sol.converged:
            raise RuntimeError(f"{name} tiled to L={L:g}, N={N}: Newton's method ended at residual "
                               f"{sol.residual:.1e}; N is too small for this L")
        out[name] = (sol.v, sol.speed)
    return out


def load(L: float = 22.0, N: int = 64) -> dict:
    """Shipped solutions as ``{name: (v, speed)}`` on an ``N``-point grid, ``E0`` included.

    ``L = 22`` is shipped (other ``N`` by spectral interpolation); at ``L = 22 m`` the solutions are
    tiled ``m`` times and polished by Newton's method on the ``N``-point grid (kept per process).
    Any other ``L`` is a ``ValueError`` naming it.

    Examples:
        >>> sols = load(88.0, 256)
        >>> round(energy(sols["E2"][0]), 4), residual_norm(ks_solver(L=88.0, N=256), sols["E2"][0]) < 1e-10
        (0.4382, True)
    """
    if abs(L - PERIOD) > 1e-12:
        periods(L)
        return {name: (v.copy(), c) for name, (v, c) in _tiled(float(L), int(N)).items()}
    with resources.files("ks_torchrl.data").joinpath(SHIPPED).open("rb") as fh:
        data = np.load(fh)
        out = {str(name): (resample(v, N), float(c))
               for name, v, c in zip(data["names"], data["states"], data["speeds"])}
    out = {"E0": (np.zeros(N), 0.0), **out}
    return out


def report(solver: SpectralSolver | None = None, n_eigenvalues: int = 8) -> list[dict]:
    """Name, energy, |speed|, residual and leading eigenvalues of each shipped solution."""
    solver = solver or ks_solver()
    rows = []
    for name, (v, c) in load(solver.grid.L, solver.grid.N).items():
        if name == "E0":
            continue
        eig = leading_eigenvalues(solver, torch.from_numpy(v), speed=c, k=n_eigenvalues)
        rows.append({"name": name, "energy": energy(v), "speed": abs(c),
                     "residual": residual_norm(solver, v, c),
                     "eigenvalues": [[float(z.real), float(z.imag)] for z in eig]})
    return rows


def regenerate(path: Path | None = None, log=print) -> Path:
    solver = ks_solver()
    found = search(solver, log=log)
    path = Path(path) if path else Path(str(resources.files("ks_torchrl.data").joinpath(SHIPPED)))
    save(found, path, solver)
    log(f"wrote {path}")
    return path


def format_table(rows: list[dict]) -> str:
    lines = [f"{'name':5} {'energy':>8} {'|c|':>7} {'residual':>9}  leading eigenvalues"]
    for r in rows:
        eig = ", ".join(f"{re:+.4f}{im:+.4f}i" if abs(im) > 1e-9 else f"{re:+.4f}"
                        for re, im in r["eigenvalues"][:6])
        lines.append(f"{r['name']:5} {r['energy']:8.4f} {r['speed']:7.4f} {r['residual']:9.1e}  {eig}")
    return "\n".join(lines)


__all__ = ["NAMES", "PERIOD", "PUBLISHED_ENERGY", "canonical_phase", "energy", "load", "periods", "regenerate",
           "report", "resample", "search", "shift", "tile", "format_table"]
