"""LQR in a box: the Galerkin truncation of Kolmogorov flow about its laminar state (32 x 32, 8 x 8 sources)."""
import math

import numpy as np
import pytest
import torch

from ks_torchrl.agents.linear import LinearModel, LQGPolicy, LQRPolicy
from ks_torchrl.envs.kolmogorov import KolmogorovEnv, laminar_state
from ks_torchrl.plant import FixedState

GRID = (32, 32)


def _start(amplitude=0.01, seed=0):
    """The laminar state plus a smooth zero-mean perturbation of RMS ``amplitude`` times Re/n."""
    env = KolmogorovEnv(grid=GRID, initial=FixedState(laminar_state(grid=GRID).reshape(-1)))
    grid = env.plant.solver.grid
    noise = torch.randn(*grid.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    noise = grid.ifft(grid.fft(noise) * (grid.wavenumber_norm <= 4))
    noise = noise - noise.mean()
    return env.plant.target + amplitude * env.distance_scale * noise / noise.pow(2).mean().sqrt()


@pytest.fixture(scope="module")
def env():
    return KolmogorovEnv(grid=GRID, action_bound=3.0, initial=FixedState(_start().reshape(-1)), batch_size=[1],
                         divergence_threshold=1e6)


@pytest.fixture(scope="module")
def model(env):
    return LinearModel.from_env(env)


@pytest.fixture(scope="module")
def policy(model):
    return LQRPolicy(model, action_weight=0.01)


def test_the_truncation_is_orthonormal_and_its_A_is_the_jacobian_on_a_mode(env, model):
    grid, n = env.plant.solver.grid, env.plant.solver.grid.n_points
    m = model.basis.shape[1]
    assert m == 2 * (8 * 17 + 8) == model.A.shape[0]          # |k_x|, |k_y| <= 8 over the half plane
    assert np.allclose(model.basis.T @ model.basis, np.eye(m), atol=1e-12)
    assert np.abs(model.basis.sum(0)).max() < 1e-12          # no mean
    # z of a field in the truncation is its RMS, and its mode is the column of A: a central
    # difference of the right-hand side (exact for the quadratic advection), not a jvp
    x, y = grid.points[..., 0], grid.points[..., 1]
    e = 0.3 * torch.cos(x - 3 * y) - 0.2 * torch.sin(2 * x + 5 * y)
    z = model.reduce(env.plant.target + e)
    assert np.isclose(np.linalg.norm(z), float(e.pow(2).mean().sqrt()))
    target, rhs = env.plant.target, env.plant.solver.rhs
    de = ((rhs(target + e) - rhs(target - e)) / 2).reshape(-1).numpy()
    assert np.allclose(model.A @ z, model.basis.T @ de / math.sqrt(n), atol=1e-10)
    # the laminar state is unstable (38 eigenvalues in the right half plane at Re 40, n 4)
    assert np.linalg.eigvals(model.A).real.max() > 2.0


def test_the_lqr_gain_stabilises_the_truncated_model(model, policy):
    Ad, Bd = model.discretise()
    assert np.abs(np.linalg.eigvals(Ad)).max() > 1.2
    gain = (model.basis.T @ policy.gain.numpy() * math.sqrt(model.target.shape[-1])).T   # K of a = -K z
    assert np.abs(np.linalg.eigvals(Ad - Bd @ gain)).max() < 0.97


def test_lqr_laminarises_the_nonlinear_box_from_a_perturbed_laminar_state(env, policy):
    env.set_seed(0)
    d = env.rollout(60, policy)["next", "distance"][0, :, 0] / env.distance_scale   # 6 time units
    d0 = float(torch.as_tensor(env.plant.distance(_start()[None]))[0, 0]) / env.distance_scale
    assert d[-1] < 0.1 * d0 and torch.isfinite(d).all()
    # uncontrolled, the same start leaves the laminar state (growth rate 2.3)
    v = _start()[None]
    for _ in range(60):
        v = env.plant.step(v, torch.zeros(1, env.plant.n_actuators))
    assert float(env.plant.distance(v)[0, 0]) / env.distance_scale > 10 * d0


def test_the_recipes_controllers_on_a_box_lqr_built_lqg_refused_in_one_line(model, policy):
    from ks_torchrl.analysis.experiments import make_controller
    from ks_torchrl.pipeline.config import load_config
    cfg = load_config("K40_easy", ["stages=[apg]", "env.grid=[32,32]", "env.action_bound=3.0"])
    lqr = make_controller("lqr", cfg, action_weight=0.01)
    assert lqr.gain.shape == (32 * 32, 64) and torch.allclose(lqr.gain, policy.gain)
    with pytest.raises(ValueError, match="law 'lqg'"):
        LQGPolicy(model)
    with pytest.raises(ValueError, match="law 'lqg'"):
        make_controller("lqg", cfg)
    # a 4 x 4 lattice of sources cannot reach the leading instability (by symmetry): said in one line
    with pytest.raises(ValueError, match="cannot reach the unstable mode of growth rate 2.3"):
        make_controller("lqr", load_config("smoke_kolmogorov"))
