"""Shipped invariant solutions against published values (Cvitanovic, Davidchack & Siminos 2010)."""
import numpy as np
import pytest
import torch

from ks_torchrl.solver import solutions
from ks_torchrl.solver import ks_solver
from ks_torchrl.solver.newton import leading_eigenvalues, newton_solve

# CDS2010, Tables of L = 22 equilibria and relative equilibria: energy, |c|, leading eigenvalue.
PUBLISHED = {
    "E1": (0.2609, 0.0, 0.1308 + 0.3341j),
    "E2": (0.4382, 0.0, 0.1390 + 0.2384j),
    "E3": (1.5876, 0.0, 0.0933),
    "TW1": (0.4649, 0.73699, 0.1156 + 0.8173j),
    "TW2": (0.6048, 0.34954, 0.3370),
}


@pytest.fixture(scope="module")
def rows():
    return {r["name"]: r for r in solutions.report()}


@pytest.mark.parametrize("name", list(PUBLISHED))
def test_shipped_solution_matches_published(name, rows):
    e, c, lam = PUBLISHED[name]
    r = rows[name]
    assert r["residual"] < 1e-10
    assert abs(r["energy"] - e) < 1e-4
    assert abs(r["speed"] - c) < 1e-4
    lead = complex(*r["eigenvalues"][0])
    assert abs(lead.real - lam.real) < 1e-4 and abs(abs(lead.imag) - abs(complex(lam).imag)) < 1e-4


def test_equilibria_are_odd_after_canonical_phase():
    sols = solutions.load()
    for name in ("E1", "E2", "E3"):
        v = sols[name][0]
        assert np.allclose(v[1:], -v[1:][::-1], atol=1e-8), name


def test_newton_recovers_e2_from_perturbation():
    solver = ks_solver()
    v = solutions.load()["E2"][0]
    rng = np.random.default_rng(1)
    sol = newton_solve(solver, v + 0.05 * rng.standard_normal(64), tol=1e-11)
    assert sol.converged and abs(solutions.energy(sol.v) - 0.4382) < 1e-4


def test_newton_finds_traveling_wave_speed():
    solver = ks_solver()
    v, c = solutions.load()["TW2"]
    sol = newton_solve(solver, solutions.shift(v, 1.3, 22.0) * 1.02, speed0=c * 0.9, tol=1e-11)
    assert sol.converged and abs(abs(sol.speed) - 0.34954) < 1e-4


def test_residual_of_a_non_solution_is_large():
    v = solutions.load()["E2"][0]
    assert solutions.residual_norm(ks_solver(), v * 1.01) > 1e-3


def test_eigenvalues_sorted_and_translation_mode_neutral():
    eig = leading_eigenvalues(ks_solver(), torch.from_numpy(solutions.load()["E2"][0]))
    assert np.all(np.diff(eig.real) <= 1e-12)
    assert np.min(np.abs(eig)) < 1e-8  # the translation direction


def test_resample_is_spectrally_exact():
    v = solutions.load()["E3"][0]
    v128 = solutions.resample(v, 128)
    assert np.allclose(v128[::2], v, atol=1e-12)
    # On the finer grid the N = 64 solution is off by its spatial truncation error only.
    assert solutions.residual_norm(ks_solver(N=128), v128) < 1e-5


def test_only_l22_is_shipped():
    with pytest.raises(ValueError, match="L = 22"):
        solutions.load(L=20.0)
