"""Kolmogorov flow as a control problem in a box: the same env, plant and transforms as on a line."""
import math

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from ks_torchrl.agents.networks import AgentsPolicy, make_local_actor
from ks_torchrl.envs import make_env
from ks_torchrl.envs.kolmogorov import KolmogorovEnv, laminar_state
from ks_torchrl.pipeline.checks import RecipeError
from ks_torchrl.pipeline.config import load_config
from ks_torchrl.plant import FixedState, PerturbedState, closed_loop
from ks_torchrl.solver import GaussianActuators, PointSensors, SpectralGrid, lattice
from ks_torchrl.transforms import ActuatorAgents

SMALL = dict(grid=(32, 32), actuator_lattice=(4, 4), sensor_lattice=(4, 4))


def small_env(batch=2, **kw):
    start = PerturbedState(laminar_state(grid=(32, 32)).reshape(-1), amplitude=2.0)
    return KolmogorovEnv(initial=start, batch_size=[batch], local_distance=True, **{**SMALL, **kw})


def test_the_box_env_passes_check_env_specs_with_its_state_shape():
    env = small_env()
    check_env_specs(env)
    td = env.rollout(3)
    assert td["next", "state"].shape == (2, 3, 32, 32)
    assert td["next", "fourier"].shape == (2, 3, 3)
    assert td["next", "local_distance"].shape == (2, 3, 16)
    # the distance is the RMS of omega - omega_L over the box
    state, target = td["next", "state"][:, -1], env.target
    assert torch.allclose(td["next", "distance"][:, -1, 0].double(), (state - target).pow(2).mean((-2, -1)).sqrt(),
                          rtol=1e-6)


def test_the_laminar_state_is_at_distance_zero_and_stays_there_uncontrolled():
    env = KolmogorovEnv(initial=FixedState(laminar_state(grid=(32, 32)).reshape(-1)), batch_size=[1], **SMALL)
    td = env.rollout(20, policy=lambda td: td.set("action", torch.zeros(1, 16)))
    assert float(td["next", "distance"].max()) < 1e-10


def test_a_source_adds_vorticity_at_its_centre_and_the_probes_read_the_lattice():
    grid = SpectralGrid((2 * math.pi, 2 * math.pi), (32, 32))
    positions = lattice(grid.lengths, (4, 4))
    act = GaussianActuators(grid, positions, sigma=0.25 * math.pi / 2, normalisation="peak")
    shapes = act.shapes
    assert shapes.shape == (16, 32, 32)
    assert torch.allclose(shapes.mean((-2, -1)), torch.zeros(16, dtype=torch.float64), atol=1e-14)   # mean free
    # peak at the centre of each source (grid point (8 j, 8 i) for lattice point (i, j))
    assert int(shapes[5].argmax()) == np.ravel_multi_index((8, 8), (32, 32))
    assert 0.9 < float(shapes[5].max()) <= 1.0
    sensors = PointSensors(grid, positions)
    field = torch.randn(3, 32, 32, dtype=torch.float64)
    idx = [8 * j * 32 + 8 * i for j in range(4) for i in range(4)]
    assert torch.allclose(sensors(field), field.flatten(-2)[:, idx], atol=1e-12)   # exact at grid points


def test_bad_layouts_are_refused_in_one_line():
    grid = SpectralGrid((2 * math.pi, 2 * math.pi), (32, 32))
    with pytest.raises(ValueError, match=r"sensor at \[7.0, 1.0\] lies outside the box"):
        PointSensors(grid, [[1.0, 1.0], [7.0, 1.0]])
    with pytest.raises(ValueError, match="need their positions"):
        GaussianActuators(grid, normalisation="peak")
    with pytest.raises(ValueError, match="normalisation 'std' is a line's"):
        GaussianActuators(grid, [[1.0, 1.0]], normalisation="std")


@pytest.mark.parametrize("override, message", [
    ("env.N=8", "env.N=8: system 'kolmogorov' is a flow in a box"),
    ("env.grid=[8,8]", r"env.grid=\[8, 8\] must hold two even counts of at least 16"),
    ("env.actuator_lattice=[32,8]", r"env.actuator_lattice=\[32, 8\] is finer than the grid"),
    ("env.sensor_lattice=[8,0]", r"env.sensor_lattice=\[8, 0\] must hold two positive counts"),
    ("env.box=[6.28,5.0]", "env.forcing_wavenumber=4: cos"),
    ("network.local_window=9", "network.local_window=9 must be from 1 to the 8 sensors"),
    ("env.actuation=jets", "env.actuation='jets' is not valid; valid values: lattice, shear"),
    ("env.actuation=shear", "network.actor=local: env.actuation=shear has global modes"),
])
def test_the_recipes_plane_keys_are_checked_in_one_line(override, message):
    with pytest.raises(RecipeError, match=message) as err:
        load_config("kolmogorov", [override])
    assert "\n" not in str(err.value)


def test_the_kolmogorov_recipe_resolves():
    cfg = load_config("kolmogorov")
    assert (cfg.env.system, cfg.env.target, list(cfg.env.actuator_lattice), cfg.env.action_bound,
            cfg.env.Re, cfg.env.forcing_wavenumber) == ("kolmogorov", "laminar", [8, 8], 3.0, 40.0, 4)


def test_make_env_in_a_box_with_noise_delay_history_and_agents():
    cfg = load_config("smoke_kolmogorov", ["env.sensor_noise=0.1", "env.observation_delay=1", "env.frame_stack=2",
                                           "network.critic_keys=[observation,state]"])
    env = make_env(cfg, batch=2)
    check_env_specs(env)
    td = env.rollout(3)
    assert td["next", "observation"].shape == (2, 3, 32)            # 2 frames of 16 probes
    assert td["next", "agents", "observation"].shape == (2, 3, 16, 2 * 9)   # 3 x 3 windows over 2 frames
    # the networks read the box's state as one vector (TorchRL's FlattenObservation), float32
    assert td["next", "state"].shape == (2, 3, 32 * 32) and td["next", "state"].dtype == torch.float32


def _agents_and_actor(setpoint):
    env = small_env(batch=1)
    agents = ActuatorAgents.for_plant(env.plant, window=3, setpoint=setpoint)
    torch.manual_seed(0)
    actor = make_local_actor(16, agents.width, hidden=[8], activations=["tanh"], bound=3.0)
    return env, agents, AgentsPolicy.of(agents, actor.module)


@pytest.mark.parametrize("setpoint, shift_y", [(False, 1), (True, 2)])
def test_a_shift_by_one_lattice_spacing_shifts_the_actions(setpoint, shift_y):
    """In x by one spacing; in y by one (the laminar setpoint cos(4 y) repeats only every two spacings
    of a 4 x 4 lattice on 2 pi, so with it the shift in y is two)."""
    env, agents, policy = _agents_and_actor(setpoint)
    gen = torch.Generator().manual_seed(1)
    v = laminar_state(grid=(32, 32)) + torch.randn(32, 32, dtype=torch.float64, generator=gen)
    base = policy(env.plant.observe(v[None]).float())[0].reshape(4, 4)           # (rows y, columns x)
    in_x = policy(env.plant.observe(torch.roll(v, 8, dims=-1)[None]).float())[0].reshape(4, 4)
    in_y = policy(env.plant.observe(torch.roll(v, 8 * shift_y, dims=-2)[None]).float())[0].reshape(4, 4)
    assert torch.allclose(in_x, torch.roll(base, 1, dims=-1), atol=1e-6)
    assert torch.allclose(in_y, torch.roll(base, shift_y, dims=-2), atol=1e-6)
    assert not torch.allclose(in_x, base, atol=1e-3)   # the state was not symmetric


def test_the_closed_loop_runs_and_differentiates_in_a_box():
    env, agents, policy = _agents_and_actor(True)
    start = env.initial.sample(2, torch.Generator().manual_seed(0)).reshape(2, 32, 32)
    traj = closed_loop(env.plant, start, steps=3, policy=policy, grad=True)
    assert traj.states.shape == (2, 4, 32, 32) and traj.actions.shape == (2, 3, 16)
    traj.distances[:, -1].sum().backward()
    grads = [p.grad for p in policy.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads) and any(g.abs().sum() > 0 for g in grads)


def test_the_gymnasium_id_of_the_box():
    gymnasium = pytest.importorskip("gymnasium")
    import ks_torchrl.envs.gym  # noqa: F401  (registers the ids)
    env = gymnasium.make("ks_torchrl/Kolmogorov-v0", grid=(32, 32), actuator_lattice=(4, 4), sensor_lattice=(4, 4),
                         bank_transient=5.0, bank_sample=5.0)
    obs, info = env.reset(seed=0)
    assert obs.shape == (16,) and env.action_space.shape == (16,) and env.action_space.high[0] == 3.0
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert np.isfinite(reward) and info["distance"].shape == (1,)


def test_the_feedback_references_build_on_the_box():
    """``ks-torchrl feedback`` on a plane recipe: the proportional law pairs each source with its probe."""
    from ks_torchrl.analysis.experiments import make_controller
    cfg = load_config("smoke_kolmogorov")
    assert make_controller("none", cfg).n_actuators == 16
    law = make_controller("proportional", cfg, gain=2.0)
    env = small_env(batch=1)
    assert torch.allclose(law.sensor_target, env.plant.observe(env.target[None])[0].float())


def test_velocity_probes_read_the_flow_at_points():
    from ks_torchrl.solver import KolmogorovFlow
    from ks_torchrl.solver.navier_stokes import VelocityProbes
    grid = SpectralGrid((2 * math.pi, 2 * math.pi), (32, 32))
    pde = KolmogorovFlow(40.0, 4)
    gen = torch.Generator().manual_seed(0)
    w = pde.laminar(grid) + grid.ifft(grid.fft(torch.randn(2, 32, 32, dtype=torch.float64, generator=gen))
                                      * (grid.wavenumber_norm <= 6))
    w = w - w.mean((-2, -1), keepdim=True)
    positions = lattice(grid.lengths, (4, 4))
    u, v = pde.velocity(w, grid)
    idx = [8 * j * 32 + 8 * i for j in range(4) for i in range(4)]   # the lattice's grid points
    assert torch.allclose(VelocityProbes(grid, positions, "u")(w), u.flatten(-2)[:, idx], atol=1e-12)
    assert torch.allclose(VelocityProbes(grid, positions, "v")(w), v.flatten(-2)[:, idx], atol=1e-12)
    speed = VelocityProbes(grid, positions, "speed")(w)
    assert torch.allclose(speed, (u * u + v * v).sqrt().flatten(-2)[:, idx], atol=1e-12)
    off = [[0.3, 1.1]]   # off the grid: the interpolant of u
    assert VelocityProbes(grid, off, "u")(pde.laminar(grid)).item() == pytest.approx(2.5 * math.sin(4 * 1.1), abs=1e-9)


def test_the_probes_kind_is_a_recipe_key():
    env = make_env(load_config("smoke_kolmogorov", ["env.sensor_kind=speed"]), batch=2)
    td = env.rollout(2)
    assert td["next", "observation"].shape == (2, 2, 16) and bool((td["next", "observation"] >= 0).all())
    gauss = make_env(load_config("smoke_kolmogorov", ["env.sensor_sigma=0.5"]), batch=1).base_env
    assert type(gauss.sensors).__name__ == "GaussianSensors"
    with pytest.raises(RecipeError, match="env.sensor_kind='pressure' is not valid"):
        load_config("smoke_kolmogorov", ["env.sensor_kind=pressure"])
    with pytest.raises(RecipeError, match="env.sensor_kind=u reads points"):
        load_config("smoke_kolmogorov", ["env.sensor_kind=u", "env.sensor_sigma=0.5"])


def test_hydrogyms_shear_modes_on_the_box():
    """K40_shear resolves; the env passes TorchRL's checks; a mode is the curl of its body force
    a sin(m y) e_x, and from the laminar state (a parallel flow: no advection) a constant amplitude
    adds exactly a sin(m y) (1 - exp(-nu m^2 t)) / (nu m^2) to the mean x-velocity."""
    from ks_torchrl.solver import ShearActuators
    cfg = load_config("K40_shear")
    assert (cfg.env.actuation, list(cfg.env.shear_modes), cfg.env.action_bound, cfg.network.actor) == \
        ("shear", [4, 5, 6, 7], 0.5, "dense")
    with pytest.raises(RecipeError, match=r"env.shear_modes=\[4, 30\] must be distinct integers"):
        load_config("K40_shear", ["env.shear_modes=[4,30]"])
    lam = laminar_state(grid=(32, 32))
    env = KolmogorovEnv(grid=(32, 32), actuation="shear", sensor_kind="speed", action_bound=0.5,
                        initial=FixedState(lam.reshape(-1)), batch_size=[2])
    check_env_specs(env)
    assert env.action_spec.shape == (2, 4) and env.observation_spec["observation"].shape == (2, 64)
    act, grid = env.plant.actuators, env.plant.solver.grid
    a = torch.tensor([[0.3, -0.2, 0.1, 0.4]], dtype=torch.float64)
    curl = grid.ifft(-grid.derivative(1, 1) * grid.fft(act.body_force(a)))            # -d f_x / d y
    assert torch.allclose(act.forcing(a), curl, atol=1e-12) and float(curl.abs().max()) > 1.0
    y = grid.points[:, 0, 1]                                                          # (N_y,)
    assert torch.allclose(act.body_force(a)[0, :, 0], 0.3 * torch.sin(4 * y) - 0.2 * torch.sin(5 * y)
                          + 0.1 * torch.sin(6 * y) + 0.4 * torch.sin(7 * y), atol=1e-12)
    pde, t = env.plant.solver.pde, 5 * env.plant.control_dt
    for i, m in enumerate((4, 5, 6, 7)):
        action = torch.zeros(1, 4, dtype=torch.float64)
        action[0, i] = -0.5
        w = lam[None]
        for _ in range(5):
            w = env.plant.step(w, action)
        u = pde.velocity(w, grid)[0].mean(-1)[0]                                    # the x-average of u(y)
        nu = pde.viscosity
        response = (1 - math.exp(-nu * m * m * t)) / (nu * m * m)
        expected = pde.velocity(lam, grid)[0][:, 0] - 0.5 * torch.sin(m * y) * response
        assert torch.allclose(u, expected, atol=1e-9), m
    with pytest.raises(ValueError, match="shear wavenumbers must be integers"):
        ShearActuators(grid, (4, 16))
