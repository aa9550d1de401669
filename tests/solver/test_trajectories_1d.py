"""The 1D systems' trajectories are bit-identical, in float64, to those of the solver before the
spatial dimension became a parameter (commit a446955): KS under every scheme and both backends,
reaction-Burgers, the tutorial's Swift-Hohenberg, with the actuators' forcing held, and the
adjoint gradient of one of them. ``python tests/solver/test_trajectories_1d.py`` rewrites the file
(only on purpose: the file is the record of the old solver)."""
from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from ks_torchrl.envs.burgers import burgers_solver
from ks_torchrl.solver import GaussianActuators, SemilinearPDE, SpectralSolver, ks_solver

DATA = Path(__file__).parent.parent / "data" / "trajectories_1d.pt"


class SwiftHohenberg(SemilinearPDE):
    """The tutorial's PDE: linear symbol r - (1 - q^2)^2, nonlinear term -v^3."""

    def __init__(self, r=0.3):
        self.r = r

    def linear_symbol(self, q):
        return (self.r - (1 - q**2) ** 2).to(torch.complex128)

    def nonlinear_symbol(self, q):
        return -torch.ones(q.shape, dtype=torch.complex128)

    def pointwise(self, v):
        return v**3

    def pointwise_derivative(self, v):
        return 3 * v**2


def _cases():
    cases = {}
    for scheme in ("sirk3", "ars443", "etdrk4"):
        for backend in ("fft", "dense"):
            cases[f"ks_{scheme}_{backend}"] = ks_solver(scheme=scheme, backend=backend)
    cases["ks_dealias"] = ks_solver(dealias=True)
    cases["burgers"] = burgers_solver()
    cases["swift_hohenberg"] = SpectralSolver(SwiftHohenberg(), L=8 * math.pi, N=64, dt=0.05)
    return cases


def _run(solver):
    gen = torch.Generator().manual_seed(0)
    v = 0.5 * torch.randn(3, solver.grid.N, generator=gen, dtype=torch.float64)
    v = v - v.mean(-1, keepdim=True)
    a = 0.3 * torch.randn(3, 4, generator=gen, dtype=torch.float64)
    g = GaussianActuators(solver.grid).forcing(a)
    out = {"advance": solver.advance(v, 200, g), "trajectory": solver.trajectory(v, 40, every=10, g=g),
           "rhs": solver.rhs(v, g)}
    return out


def _gradient():
    solver = ks_solver()
    gen = torch.Generator().manual_seed(1)
    v = 0.5 * torch.randn(2, 64, generator=gen, dtype=torch.float64)
    a = torch.zeros(2, 5, 4, dtype=torch.float64, requires_grad=True)
    g = GaussianActuators(solver.grid).forcing(a)
    solver.advance_sequence(v, 5, g)[:, -1].pow(2).sum().backward()
    return a.grad


def reference() -> dict:
    out = {name: _run(solver) for name, solver in _cases().items()}
    out["adjoint_gradient"] = {"grad": _gradient()}
    return out


@pytest.fixture(autouse=True)
def one_thread():
    """The record was made on one thread, as the suite's workers run: the FFTs' sums depend on it."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("name", sorted(_cases()))
def test_trajectory_bit_identical(name):
    saved = torch.load(DATA, weights_only=True)[name]
    now = _run(_cases()[name])
    for key, value in saved.items():
        assert torch.equal(now[key], value), f"{name} {key}: max difference {(now[key] - value).abs().max():.3g}"


def test_adjoint_gradient_bit_identical():
    saved = torch.load(DATA, weights_only=True)["adjoint_gradient"]["grad"]
    assert torch.equal(_gradient(), saved)


if __name__ == "__main__":
    torch.set_num_threads(1)   # as the suite's workers run (conftest.py): the FFTs' sums depend on it
    torch.save(reference(), DATA)
    print("wrote", DATA)
