"""Batched solver behaviour: mean mode, batching, dtypes, dealiasing, bad input."""
import math

import pytest
import torch

from ks_torchrl.solver import GaussianActuators, PointSensors, SpectralGrid, SpectralSolver


def chaotic_state(batch=(), seed=0):
    gen = torch.Generator().manual_seed(seed)
    v = 0.5 * torch.randn(*batch, 64, dtype=torch.float64, generator=gen)
    v = v - v.mean(-1, keepdim=True)
    # Relax with ETDRK4, whose exact linear propagator removes the grid-scale noise at once
    # (the paper's scheme damps stiff modes only slowly, see test_paper_scheme_damps_stiff_modes_slowly).
    return SpectralSolver(scheme="etdrk4").advance(v, 400)


def test_mean_conserved_under_non_zero_mean_forcing():
    solver = SpectralSolver()
    v = chaotic_state((4,))
    g = GaussianActuators(solver.grid).forcing(torch.full((4, 4), 0.5, dtype=torch.float64))
    assert float(g.mean()) > 0.03  # this forcing has a non-zero spatial mean
    out = solver.advance(v, 200, g)
    assert float(out.mean(-1).abs().max()) < 1e-12


def test_mean_drifts_at_forcing_mean_when_not_conserved():
    solver = SpectralSolver(conserve_mean=False)
    v = chaotic_state((2,))
    g = torch.full((2, 64), 0.2, dtype=torch.float64)
    out = solver.advance(v, 100, g)  # 5 time units
    assert torch.allclose(out.mean(-1), torch.full((2,), 1.0, dtype=torch.float64), atol=1e-10)


def test_batched_equals_individual_runs():
    solver = SpectralSolver()
    v = chaotic_state((3,))
    g = torch.randn(3, 64, dtype=torch.float64) * 0.1
    batched = solver.advance(v, 50, g)
    single = torch.stack([solver.advance(v[i], 50, g[i]) for i in range(3)])
    assert torch.allclose(batched, single, atol=1e-12)
    assert solver.advance(chaotic_state((2, 3)), 5).shape == (2, 3, 64)


def test_float32_tracks_float64_over_short_time():
    v = chaotic_state((2,))
    out64 = SpectralSolver().advance(v, 40)
    out32 = SpectralSolver(dtype=torch.float32).advance(v.float(), 40)
    assert out32.dtype == torch.float32
    assert float((out32.double() - out64).abs().max()) < 1e-4


def test_dealiasing_removes_high_modes_of_nonlinear_term():
    solver = SpectralSolver(dealias=True)
    n = torch.arange(33)
    assert torch.all(solver.nonlinear_symbol[n >= 64 / 3] == 0)
    v = chaotic_state()
    assert float((solver.advance(v, 20) - SpectralSolver().advance(v, 20)).abs().max()) < 1e-6


def test_trajectory_and_step_consistent():
    solver = SpectralSolver()
    v = chaotic_state()
    traj = solver.trajectory(v, 10, every=5)
    assert traj.shape == (3, 64)
    assert torch.allclose(traj[-1], solver.advance(v, 10))
    assert torch.allclose(solver.step(v), solver.advance(v, 1))


@pytest.mark.parametrize("bad", [torch.zeros(63, dtype=torch.float64), torch.zeros(2, 32)])
def test_wrong_state_shape_raises(bad):
    with pytest.raises(ValueError, match="shape"):
        SpectralSolver().advance(bad, 1)


@pytest.mark.parametrize("kwargs,match", [({"dt": 0.0}, "dt"), ({"N": 63}, "N"), ({"L": -1.0}, "L")])
def test_bad_parameters_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SpectralSolver(**kwargs)


def test_rhs_matches_finite_difference_of_step():
    solver = SpectralSolver(dt=1e-4, scheme="etdrk4")
    v = chaotic_state()
    fd = (solver.advance(v, 1) - v) / 1e-4
    assert float((fd - solver.rhs(v)).abs().max()) < 1e-2 * float(solver.rhs(v).abs().max())


def test_jacobian_matches_directional_derivative():
    solver = SpectralSolver()
    v = chaotic_state()
    d = torch.randn(64, dtype=torch.float64)
    eps = 1e-6
    fd = (solver.rhs(v + eps * d, speed=0.3) - solver.rhs(v - eps * d, speed=0.3)) / (2 * eps)
    assert torch.allclose(solver.jacobian(v, speed=0.3) @ d, fd, atol=1e-6)


class TestActuatorsAndSensors:
    grid = SpectralGrid(22.0, 64)

    def test_paper_defaults_and_std_normalisation(self):
        act = GaussianActuators(self.grid)
        assert torch.allclose(act.positions, torch.tensor([0.0, 5.5, 11.0, 16.5], dtype=torch.float64))
        peak = (2 * math.pi * 0.4) ** -0.5
        assert abs(float(act.shapes[0, 0]) - peak) < 1e-12
        assert abs(float(GaussianActuators(self.grid, normalisation="peak").shapes.max()) - 1.0) < 1e-12
        assert act.normalisation == "std"
        torch.testing.assert_close(GaussianActuators(self.grid, normalisation="std").shapes, act.shapes, rtol=0, atol=0)

    def test_shapes_wrap_around_the_period(self):
        act = GaussianActuators(self.grid, positions=[0.0])
        s = act.shapes[0]
        assert torch.allclose(s[1:], s[1:].flip(0), atol=1e-14)  # symmetric about x = 0 = L

    def test_unit_area_normalisation_integrates_to_one(self):
        act = GaussianActuators(self.grid, sigma=0.4, normalisation="area")
        assert torch.allclose(act.shapes.sum(-1) * self.grid.dx, torch.ones(4, dtype=torch.float64), atol=1e-8)

    def test_variance_reading_is_the_unit_area_gaussian_of_that_variance(self):
        act = GaussianActuators(self.grid, sigma=0.4, normalisation="variance")
        assert torch.allclose(act.shapes.sum(-1) * self.grid.dx, torch.ones(4, dtype=torch.float64), atol=1e-8)
        # the prefactor is the paper's (2 pi sigma)^(-1/2); the width is sqrt(0.4), not 0.4
        assert abs(float(act.shapes[0, 0]) - (2 * math.pi * 0.4) ** -0.5) < 1e-12
        same = GaussianActuators(self.grid, sigma=math.sqrt(0.4), normalisation="area")
        torch.testing.assert_close(act.shapes, same.shapes, rtol=0, atol=1e-14)
        area_std = GaussianActuators(self.grid).shapes.sum(-1) * self.grid.dx
        assert torch.allclose(1.0 / area_std, torch.full((4,), 1.58, dtype=torch.float64), atol=0.01)

    def test_sensors_exact_off_grid(self):
        q = 2 * math.pi / 22
        v = torch.sin(3 * q * self.grid.x) + 0.5 * torch.cos(q * self.grid.x)
        pos = torch.tensor([0.123, 2.75, 7.777, 21.9], dtype=torch.float64)
        exact = torch.sin(3 * q * pos) + 0.5 * torch.cos(q * pos)
        assert torch.allclose(PointSensors(self.grid, pos)(v), exact, atol=1e-12)
        assert torch.allclose(PointSensors(self.grid)(v), torch.sin(3 * q * PointSensors(self.grid).positions)
                              + 0.5 * torch.cos(q * PointSensors(self.grid).positions), atol=1e-12)

    def test_bad_normalisation_and_amplitudes(self):
        with pytest.raises(ValueError, match="gauss"):
            GaussianActuators(self.grid, normalisation="gauss")
        with pytest.raises(ValueError, match="'seed' was renamed to 'std'"):
            GaussianActuators(self.grid, normalisation="seed")
        with pytest.raises(ValueError, match="last dimension 4"):
            GaussianActuators(self.grid).forcing(torch.zeros(3, dtype=torch.float64))


def test_paper_scheme_damps_stiff_modes_slowly():
    """Kar's scheme is A- but not L-stable: a stiff mode is multiplied by (1 + a/2) / (1 - a/2)
    per step, a = dt * lambda, close to -1 for the grid-scale modes, where ETDRK4 gives exp(a)."""
    grid = SpectralGrid()
    n = 30
    v = 1e-8 * torch.cos(2 * math.pi * n / 22 * grid.x)  # amplitude small enough to be linear
    lam = float(SpectralSolver().linear_symbol[n].real)
    a = 0.05 * lam
    ratio = lambda s: float(torch.fft.rfft(SpectralSolver(scheme=s).step(v))[n].real / torch.fft.rfft(v)[n].real)
    assert abs(ratio("sirk3") - (1 + a / 2) / (1 - a / 2)) < 1e-9
    assert ratio("sirk3") < -0.98
    assert abs(ratio("etdrk4") - math.exp(a)) < 1e-12


@pytest.mark.parametrize("scheme", ["sirk3", "ars443", "etdrk4"])
@pytest.mark.parametrize("conserve_mean", [True, False])
def test_dense_backend_agrees_with_fft(scheme, conserve_mean):
    v = chaotic_state((5,))
    g = GaussianActuators(SpectralGrid()).forcing(0.5 * (2 * torch.rand(5, 4, dtype=torch.float64) - 1))
    fft = SpectralSolver(scheme=scheme, conserve_mean=conserve_mean)
    dense = SpectralSolver(scheme=scheme, conserve_mean=conserve_mean, backend="dense")
    for n in (1, 7):
        torch.testing.assert_close(dense.advance(v, n, g), fft.advance(v, n, g), rtol=0, atol=1e-12)
    torch.testing.assert_close(dense.advance(v, 200), fft.advance(v, 200), rtol=0, atol=1e-9)  # chaotic: 10 time units


def test_dense_backend_gradient_matches_fft():
    v = chaotic_state((3,))
    grads = []
    for backend in ("fft", "dense"):
        a = torch.zeros(3, 4, dtype=torch.float64, requires_grad=True)
        solver = SpectralSolver(backend=backend)
        out = solver.advance(v, 20, GaussianActuators(solver.grid).forcing(a))
        out.pow(2).sum().backward()
        grads.append(a.grad)
    assert float(grads[0].abs().max()) > 1e-3
    torch.testing.assert_close(grads[1], grads[0], rtol=1e-9, atol=1e-12)


@pytest.mark.compiles
def test_compiled_dense_advance_agrees_with_fft():
    v = chaotic_state((4,))
    g = 0.1 * torch.randn(4, 64, dtype=torch.float64)
    compiled = SpectralSolver(backend="dense", compile=True, compile_steps=5)
    # 12 = two compiled blocks of 5 and two eager steps
    torch.testing.assert_close(compiled.advance(v, 12, g), SpectralSolver().advance(v, 12, g), rtol=0, atol=1e-12)


@pytest.mark.parametrize("kwargs, match", [({"backend": "matrix"}, "unknown backend 'matrix'"),
                                           ({"compile_steps": 0}, "compile_steps must be a positive integer, got 0")])
def test_bad_backend_options_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SpectralSolver(**kwargs)


def test_compile_without_dense_backend_is_refused():
    with pytest.raises(ValueError, match="compile=True needs backend='dense'"):
        SpectralSolver(compile=True)


@pytest.mark.compiles
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_compiled_dense_on_cuda_agrees_with_cpu():
    v = chaotic_state((16,))
    g = 0.1 * torch.randn(16, 64, dtype=torch.float64)
    gpu = SpectralSolver(backend="dense", compile=True, device="cuda")
    out = gpu.advance(v.cuda(), 20, g.cuda())
    again = gpu.advance(v.cuda(), 20, g.cuda())   # replays the captured graph
    torch.testing.assert_close(out.cpu(), SpectralSolver().advance(v, 20, g), rtol=0, atol=1e-11)
    torch.testing.assert_close(again, out)
