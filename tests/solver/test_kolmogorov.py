"""Kolmogorov flow (2D vorticity form): the laminar state, exponax, the energy budget, linear stability.

The numbers asserted are measured properties of the discrete system, recorded in
kolmogorov_validation.md (Re_c = 9.96692 for n = 4 on the 2 pi box, the same at N = 32 and 64).
"""
import math

import numpy as np
import pytest
import torch

from ks_torchrl.solver import SpectralSolver
from ks_torchrl.solver.lyapunov import lyapunov_exponents
from ks_torchrl.solver.navier_stokes import KolmogorovFlow
from ks_torchrl.solver.newton import leading_eigenvalues, newton_solve

BOX = (2 * math.pi, 2 * math.pi)


def kolmogorov(Re=40.0, n=4, N=32, scheme="etdrk2", dt=0.01, drag=0.0):
    return SpectralSolver(KolmogorovFlow(Re=Re, n=n, drag=drag), L=BOX, N=(N, N), dt=dt, scheme=scheme)


def smooth_perturbation(grid, seed=0, kmax=4, amplitude=3.0):
    """A random smooth vorticity field (modes |k| <= kmax, max |w| = amplitude), [y, x]."""
    rng = np.random.default_rng(seed)
    pts = grid.points.numpy()
    x, y = pts[..., 0], pts[..., 1]
    w = np.zeros(grid.shape)
    for kx in range(-kmax, kmax + 1):
        for ky in range(-kmax, kmax + 1):
            if 0 < kx * kx + ky * ky <= kmax * kmax:
                w += rng.normal() / (kx * kx + ky * ky) * np.cos(kx * x + ky * y + rng.uniform(0, 2 * np.pi))
    return torch.from_numpy(amplitude * w / np.abs(w).max())


@pytest.mark.parametrize("scheme", ["etdrk2", "etdrk4", "sirk3"])
def test_laminar_state_is_steady(scheme):
    solver = kolmogorov(scheme=scheme)
    w = solver.pde.laminar(solver.grid)
    scale = float(w.abs().max())
    assert scale == pytest.approx(40.0 / 4, rel=1e-14)   # omega_L = -(Re / n) cos(n y)
    assert float(solver.rhs(w).abs().max()) / scale < 1e-12
    drift = float((solver.advance(w, 200) - w).abs().max()) / scale
    assert drift < 1e-10
    # a non-steady state is detected by the same measure
    moved = solver.advance(w * 1.1, 200)
    assert float((moved - w * 1.1).abs().max()) / scale > 1e-3


def test_laminar_energy_and_dissipation():
    pde = KolmogorovFlow(Re=40.0, n=4)
    grid = kolmogorov().grid
    w = pde.laminar(grid)
    e, d, i = float(pde.energy(w, grid)), float(pde.dissipation(w, grid)), float(pde.input_power(w, grid))
    # U = Re / n^2 = 2.5: E_L = U^2 / 4, D_L = nu U^2 n^2 / 2 (and I_L = D_L: the budget balances)
    assert e == pytest.approx(2.5**2 / 4, rel=1e-12) and e == pytest.approx(pde.laminar_energy(), rel=1e-12)
    assert d == pytest.approx(2.5**2 * 16 / 80, rel=1e-12) and d == pytest.approx(pde.laminar_dissipation(), rel=1e-12)
    assert i == pytest.approx(d, rel=1e-12)
    # with drag the laminar amplitude is chi / (nu n^2 + alpha)
    dragged = KolmogorovFlow(Re=40.0, n=4, drag=0.1)
    w = dragged.laminar(grid)
    assert float(dragged.energy(w, grid)) == pytest.approx((1 / (16 / 40 + 0.1)) ** 2 / 4, rel=1e-12)
    assert float(dragged.energy(w, grid)) == pytest.approx(dragged.laminar_energy(), rel=1e-12)


def test_energy_budget_of_a_trajectory():
    """dE/dt = I - D - 2 alpha E along a trajectory (central difference in time, dt = 0.01)."""
    solver = kolmogorov(drag=0.05)
    pde, grid = solver.pde, solver.grid
    w0 = solver.advance(pde.laminar(grid) + smooth_perturbation(grid, seed=3), 200)
    w = solver.trajectory(w0, 2)
    de_dt = float(pde.energy(w[2], grid) - pde.energy(w[0], grid)) / (2 * solver.dt)
    mid = w[1]
    budget = float(pde.input_power(mid, grid) - pde.dissipation(mid, grid) - 2 * 0.05 * pde.energy(mid, grid))
    assert abs(de_dt) > 1e-2                      # the state is far from steady
    assert de_dt == pytest.approx(budget, rel=1e-3, abs=1e-4)


#: exponax's run, in a process of its own: JAX's threads must not meet a later fork of the suite's
#: worker (collector workers), and importing it in a worker that ran a wandb test trips wandb's hooks
EXPONAX_RUN = """
import sys, math, numpy as np, jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp, exponax
w0 = np.load(sys.argv[1])
stepper = exponax.stepper.KolmogorovFlowVorticity(2, 2 * math.pi, w0.shape[0], 0.01, diffusivity=1 / 40, drag=0.0,
                                                  injection_mode=4, injection_scale=-1.0)
run = jax.jit(lambda u: jax.lax.scan(lambda s, _: (stepper(s), None), u, None, length=int(sys.argv[3]))[0])
np.save(sys.argv[2], -np.asarray(run(jnp.asarray(-w0.T[None])))[0].T)   # ours [y, x] = -(exponax [x, y]).T
"""


def test_matches_exponax_over_ten_time_units(tmp_path):
    import importlib.util
    import subprocess
    import sys
    if importlib.util.find_spec("exponax") is None or importlib.util.find_spec("jax") is None:
        pytest.skip("exponax is not installed (pip install .[peers])")
    n_points, steps = 32, 1000
    solver = kolmogorov(N=n_points)
    w0 = solver.pde.laminar(solver.grid) + smooth_perturbation(solver.grid, seed=1)
    ours = solver.advance(w0, steps).numpy()
    np.save(tmp_path / "w0.npy", w0.numpy())
    subprocess.run([sys.executable, "-c", EXPONAX_RUN, str(tmp_path / "w0.npy"), str(tmp_path / "out.npy"), str(steps)],
                   check=True, timeout=120, env={**__import__("os").environ, "JAX_PLATFORMS": "cpu"})
    theirs = np.load(tmp_path / "out.npy")
    w0 = w0.numpy()
    assert np.linalg.norm(ours - w0) / np.linalg.norm(w0) > 0.1   # the flow has moved far
    assert np.linalg.norm(ours - theirs) / np.linalg.norm(theirs) <= 1e-6


def test_laminar_state_loses_stability_between_re_9_9_and_10_1():
    """Leading eigenvalue of the laminar flow (n = 4, 2 pi box): measured Re_c = 9.96692."""
    def leading(Re, N=32, **kw):
        solver = kolmogorov(Re=Re, N=N)
        return leading_eigenvalues(solver, solver.pde.laminar(solver.grid), k=4, **kw)

    at_40 = leading(40.0)
    assert at_40[0].real > 2.0                       # measured 2.3387 at N = 32, 2.3534 at N = 64
    assert abs(at_40[0] - at_40[1]) < 1e-8           # a pair (the x-translates of one mode)
    # near Re_c the unstable mode is large-scale (k_x = 1): N = 16 gives it to 4e-5
    assert -0.01 < leading(9.9, N=16)[0].real < 0     # measured -0.002504 (N = 16), -0.002539 (N = 32)
    assert 0 < leading(10.1, N=16)[0].real < 0.01     # measured +0.005118 (N = 16), +0.005079 (N = 32)
    assert leading(5.0, N=16)[0].real == pytest.approx(-0.18659, abs=1e-5)


def test_arnoldi_matches_dense_eigenvalues_in_a_small_box():
    solver = kolmogorov(Re=40.0, N=16)
    w = solver.pde.laminar(solver.grid) + 0.1 * smooth_perturbation(solver.grid, seed=2)
    dense = leading_eigenvalues(solver, w, k=6, method="dense")
    arnoldi = leading_eigenvalues(solver, w, k=6, method="arnoldi")
    assert dense[0].real > 0
    np.testing.assert_allclose(np.sort_complex(arnoldi), np.sort_complex(dense), atol=1e-8)


def test_newton_converges_to_laminar_state_in_a_box():
    solver = kolmogorov(Re=40.0, N=16)
    laminar = solver.pde.laminar(solver.grid)
    guess = 1.1 * laminar + 0.2 * smooth_perturbation(solver.grid, seed=4, kmax=3)
    sol = newton_solve(solver, guess, tol=1e-10)
    assert sol.converged and sol.v.shape == (16, 16)
    assert np.abs(sol.v - laminar.numpy()).max() < 1e-8


def test_lyapunov_exponent_of_stable_laminar_flow_is_its_leading_eigenvalue():
    """On the (stable) laminar fixed point the largest Lyapunov exponent is the leading
    eigenvalue's real part: Re = 9.9, just below Re_c, where the next eigenvalue is 0.1 lower."""
    solver = kolmogorov(Re=9.9, N=16)
    laminar = solver.pde.laminar(solver.grid)
    lead = leading_eigenvalues(solver, laminar, k=1)[0].real
    r = lyapunov_exponents(solver, n_exponents=1, t_end=60.0, n_trajectories=1, t_transient=0.0,
                           t_tangent_transient=60.0, v0=laminar[None])
    assert -0.01 < lead < 0                            # measured -0.002504 at N = 16
    assert r["exponents"][0] == pytest.approx(lead, abs=1e-3)
    assert r["mean_energy"] == pytest.approx(solver.pde.laminar_energy(), rel=1e-10)


def test_the_checkpointed_gradient_equals_autograd_through_every_step():
    """In a box the solver's default gradient recomputes each call's FFT steps in the backward
    (``gradient="checkpoint"``); the gradient is autograd's through every step, to round-off."""
    grads = []
    for gradient in ("adjoint", "checkpoint", "autograd"):
        solver = SpectralSolver(KolmogorovFlow(40.0, 4), L=(2 * math.pi, 2 * math.pi), N=(16, 16), dt=0.01,
                                scheme="etdrk2", gradient=gradient)
        gen = torch.Generator().manual_seed(0)
        w = solver.pde.laminar(solver.grid) + torch.randn(2, 16, 16, dtype=torch.float64, generator=gen)
        g = torch.zeros(2, 16, 16, dtype=torch.float64, requires_grad=True)
        v = w
        for _ in range(3):
            v = solver.advance(v, 5, g)
        v.pow(2).sum().backward()
        grads.append(g.grad)
    assert grads[2].abs().max() > 1e-3
    torch.testing.assert_close(grads[0], grads[2], rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(grads[1], grads[2], rtol=1e-10, atol=1e-12)


def test_shell_power_puts_a_mode_in_its_shell_and_sums_to_the_mean_square():
    from ks_torchrl.solver import SpectralGrid
    grid = SpectralGrid(BOX, (32, 32))
    x, y = grid.points[..., 0], grid.points[..., 1]
    w = torch.cos(3 * x + 4 * y) + 0.5 * torch.sin(2 * y)   # |n| = 5 and 2
    power = grid.shell_power(w)
    assert power[5].item() == pytest.approx(0.5) and power[2].item() == pytest.approx(0.125)
    assert power.sum().item() == pytest.approx(w.pow(2).mean().item())
    assert power[torch.tensor([j not in (2, 5) for j in range(power.shape[0])])].abs().max() < 1e-28
