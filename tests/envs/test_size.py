"""KS at any size: the recipe's size keys, the layouts, the sensors, the targets tiled at L = 22 m."""
import math

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from ks_torchrl.envs import KuramotoSivashinskyEnv, make_env, size_options
from ks_torchrl.envs.ks import layout
from ks_torchrl.pipeline.checks import RecipeError
from ks_torchrl.pipeline.config import load_config
from ks_torchrl.solver import GaussianActuators, GaussianSensors, SpectralGrid, ks_solver, solutions
from ks_torchrl.solver.newton import residual_norm


@pytest.mark.parametrize("L, N", [(88.0, 256), (220.0, 512), (44.0, 100)])
def test_tiled_equilibria_are_equilibria_of_the_long_domain(L, N):
    """E1-E3 tiled L/22 times and polished on the N-point grid: a residual below 1e-10 there, the
    energy of the L = 22 solution, and period 22 (a shift by 22 leaves them as they are)."""
    sols, short = solutions.load(L, N), solutions.load(22.0, 64)
    solver = ks_solver(L=L, N=N)
    for name in ("E1", "E2", "E3"):
        v = sols[name][0]
        assert residual_norm(solver, v) < 1e-10
        assert solutions.energy(v) == pytest.approx(solutions.energy(short[name][0]), rel=1e-6)
        assert np.abs(solutions.shift(v, 22.0, L) - v).max() < 1e-8
        # not an equilibrium of another length: the check can fail
        assert residual_norm(ks_solver(L=L * 1.05, N=N), v) > 1e-3


def test_targets_exist_where_the_recipe_allows_them():
    assert torch.equal(KuramotoSivashinskyEnv(target="E0", L=200.0, N=512).plant.target, torch.zeros(512, dtype=torch.float64))
    with pytest.raises(ValueError, match="L=100.0 is not a multiple of 22"):
        solutions.load(100.0, 256)
    with pytest.raises(RecipeError, match="env.target=E2 at env.L=200"):
        load_config("smoke", ["env.L=200", "env.N=512"])


@pytest.mark.parametrize("override, message", [
    (["env.N=8"], "env.N=8 is too small for env.L=200"),
    (["env.N=511"], "env.N=511 must be even"),
    (["env.n_actuators=600"], "env.n_actuators=600: more than the env.N=512"),
    (["env.sensor_placement=actuators", "env.n_actuators=80"], "needs env.n_sensors \\(4\\) equal to env.n_actuators \\(80\\)"),
    (["env.sensor_sigma=0.1"], "env.sensor_sigma=0.1 is narrower than the grid spacing"),
    (["env.sensor_placement=middle"], "env.sensor_placement"),
    (["env.actuator_gain=0"], "env.actuator_gain=0"),
])
def test_bad_sizes_are_refused_in_one_line(override, message):
    with pytest.raises(RecipeError, match=message):
        load_config("smoke", ["env.L=200", "env.N=512", "env.target=E0", *override])


def test_an_unsized_system_refuses_the_size_keys():
    with pytest.raises(RecipeError, match="env.L=44.0: system 'burgers' has no size keys"):
        load_config("burgers", ["env.L=44"])


def test_the_default_plant_is_the_papers():
    cfg = load_config("E2")
    assert size_options(cfg) == {}
    plant = make_env(cfg, batch=1).base_env.plant
    assert plant.actuators.positions.tolist() == [0.0, 5.5, 11.0, 16.5]
    assert plant.sensors.positions.tolist() == [2.75, 8.25, 13.75, 19.25]
    assert plant.solver.grid.N == 64 and plant.solver.grid.L == 22.0


def test_a_long_plant_from_the_recipe_keys():
    cfg = load_config("smoke", ["env.L=88", "env.N=256", "env.n_actuators=16", "env.n_sensors=16", "env.target=E2",
                                "env.frame_stack=1"])
    env = make_env(cfg, batch=3)
    check_env_specs(env)
    plant = env.base_env.plant
    assert plant.actuators.positions.tolist() == [5.5 * i for i in range(16)]
    assert plant.sensors.positions.tolist() == [5.5 * i + 2.75 for i in range(16)]
    assert env.rollout(2)["next", "observation"].shape == (3, 2, 16)
    # the tiled target reads the same at every tile's sensors as E2 at L = 22
    short = make_env(load_config("smoke", ["env.frame_stack=1"]), batch=1).base_env.plant
    assert torch.allclose(plant.observe(plant.target), short.observe(short.target).repeat(4), atol=1e-9)


def test_layout_staggered_or_at_the_actuators():
    assert layout(22.0) == ([0.0, 5.5, 11.0, 16.5], [2.75, 8.25, 13.75, 19.25])
    act, sen = layout(200.0, 80, 80, "actuators")
    assert act == sen and len(act) == 80 and act[1] == 2.5
    with pytest.raises(ValueError, match="n_sensors=4 must equal the 80 actuators"):
        layout(200.0, 80, 4, "actuators")


def test_gaussian_sensors_average_a_wave_by_its_gaussian_factor():
    """The average of sin(qx) under a Gaussian of standard deviation s, read at x_i, is
    exp(-q^2 s^2 / 2) sin(q x_i) (the Gaussian's Fourier transform), for s well resolved by the grid."""
    grid = SpectralGrid(200.0, 512)
    positions = [0.5, 37.0, 101.3]
    sensors = GaussianSensors(grid, positions, sigma=1.0)
    q = 2 * math.pi * 20 / 200.0
    v = torch.sin(q * grid.x)[None]
    expected = math.exp(-(q**2) / 2) * torch.sin(q * torch.tensor(positions, dtype=torch.float64))
    assert torch.allclose(sensors(v)[0], expected, atol=1e-6)
    assert not torch.allclose(sensors(v)[0], torch.sin(q * torch.tensor(positions, dtype=torch.float64)), atol=1e-2)


def test_actuator_gain_scales_the_forcing():
    grid = SpectralGrid(200.0, 512)
    a = torch.rand(2, 80, dtype=torch.float64)
    base = GaussianActuators(grid, [2.5 * i for i in range(80)], 1.0, "peak")
    gained = GaussianActuators(grid, [2.5 * i for i in range(80)], 1.0, "peak", gain=7.5)
    assert torch.allclose(gained.forcing(a), 7.5 * base.forcing(a))
    assert gained.shapes.max() == pytest.approx(7.5, rel=1e-3)   # peak shapes: the gain is the peak


def test_the_size_keys_of_the_recipe_and_of_the_env_agree():
    from dataclasses import fields

    from ks_torchrl.envs import SIZE_KEYS
    from ks_torchrl.pipeline.size import SizeConfig
    assert {f.name: f.default for f in fields(SizeConfig)} == SIZE_KEYS


def test_the_long_recipes_resolve_and_refuse_a_coarse_grid():
    cfg = load_config("L200")
    assert (cfg.env.L, cfg.env.N, cfg.env.n_actuators, cfg.env.target, cfg.network.actor) == (200.0, 256, 80, "E0", "local")
    assert (load_config("L500").env.n_actuators, load_config("L88_E2").env.target) == (200, "E2")
    with pytest.raises(RecipeError, match="env.N=8 is too small for env.L=200"):
        load_config("L200", ["env.N=8"])


def test_the_solver_gradient_key_picks_autograd_through_the_fft_steps_with_the_adjoints_gradient():
    """``env.solver_gradient=autograd``: the plant's solver differentiates its FFT steps by autograd
    (the cheaper path on long grids) and gives the dense adjoint's gradient to round-off; a bad
    value is refused in one line."""
    from ks_torchrl.plant import closed_loop

    grads = {}
    for mode in ("adjoint", "autograd"):
        cfg = load_config("L88_E2", ["stages=[ddpg]", f"env.solver_gradient={mode}", "env.compile_gradient=false"])
        env = make_env(cfg, batch=2, train=False, seed=3)
        env.reset()   # two attractor states of the evaluation bank
        plant = env.base_env.plant
        assert plant.solver.gradient == mode
        theta = torch.zeros(2, 3, plant.n_actuators, dtype=plant.dtype, requires_grad=True)
        closed_loop(plant, env.base_env.state, 3, actions=0.5 * torch.tanh(theta + 0.1), grad=True).distances[:, 1:].sum().backward()
        grads[mode] = theta.grad
    assert grads["adjoint"].abs().max() > 1e-4
    torch.testing.assert_close(grads["autograd"], grads["adjoint"], rtol=1e-9, atol=1e-12)
    with pytest.raises(RecipeError, match="env.solver_gradient='tape'"):
        load_config("L88_E2", ["env.solver_gradient=tape"])
