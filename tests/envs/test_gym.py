"""The gymnasium ids of ks_torchrl.envs.gym: the checker passes, the plant is the recipe's."""
import doctest
import logging
import warnings

import numpy as np
import pytest
import torch

gymnasium = pytest.importorskip("gymnasium")

import ks_torchrl.envs.gym as ks_gym  # noqa: E402  (registers the ids)
from gymnasium.utils.env_checker import check_env  # noqa: E402

from ks_torchrl.envs import get_system, make_env  # noqa: E402
from ks_torchrl.pipeline.config import load_config  # noqa: E402

RECIPES = {"ks_torchrl/KS-E1-v0": "E1", "ks_torchrl/KS-E2-v0": "E2", "ks_torchrl/KS-E3-v0": "E3",
           "ks_torchrl/Burgers-v0": "burgers"}


def test_ids_registered():
    assert set(ks_gym.SETTINGS) == set(RECIPES) | {"ks_torchrl/Kolmogorov-v0"}   # the box: test_kolmogorov_env.py
    assert set(RECIPES) <= set(gymnasium.registry)


@pytest.mark.parametrize("env_id", sorted(RECIPES))
def test_check_env_passes_without_warnings(env_id):
    env = gymnasium.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # gymnasium's checker reports its doubts as UserWarnings
        check_env(env.unwrapped)
    assert isinstance(env.observation_space, gymnasium.spaces.Box) and env.observation_space.shape == (4,)
    assert env.action_space == gymnasium.spaces.Box(-0.5, 0.5, (4,), np.float32)


def test_observation_is_the_sensors_and_distance_is_info():
    env = gymnasium.make("ks_torchrl/KS-E2-v0")
    obs, info = env.reset(seed=3)
    base = env.unwrapped.torchrl_env
    assert obs.shape == (4,) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs, base.plant.observe(base.state).float().numpy())
    assert set(info) == {"distance"}
    np.testing.assert_allclose(info["distance"], base.plant.distance(base.state).numpy(), rtol=1e-6)
    obs2, reward, terminated, truncated, info2 = env.step(np.zeros(4, dtype=np.float64))  # float64 actions too
    assert type(reward) is float and terminated is False and truncated is False
    assert obs2.shape == (4,) and set(info2) == {"distance"}


def test_seeding():
    env = gymnasium.make("ks_torchrl/KS-E2-v0")
    a, _ = env.reset(seed=5)
    b, _ = env.reset()
    c, _ = env.reset(seed=5)
    d, _ = env.reset()
    np.testing.assert_array_equal(a, c)
    np.testing.assert_array_equal(b, d)
    assert not np.array_equal(a, b)
    # unseeded envs start from different states (the TorchRL env is seeded from OS entropy)
    firsts = [gymnasium.make("ks_torchrl/KS-E2-v0").reset()[0] for _ in range(3)]
    assert len({f.tobytes() for f in firsts}) > 1


@pytest.mark.parametrize("env_id", sorted(RECIPES))
def test_plant_is_the_recipes(env_id):
    """Same actuators, sensors, target, control interval, bound, reward and training bank as
    ``make_env`` builds from the id's recipe; an episode is eval.t_end long."""
    cfg = load_config(RECIPES[env_id])
    gym_env = gymnasium.make(env_id).unwrapped.torchrl_env
    ref = make_env(cfg, batch=1, train=False, include_state=False).base_env
    assert gym_env.batch_size == torch.Size([]) and not gym_env.include_state
    assert type(gym_env) is type(ref)
    torch.testing.assert_close(gym_env.actuators.shapes, ref.actuators.shapes, rtol=0, atol=0)
    torch.testing.assert_close(gym_env.target, ref.target, rtol=0, atol=0)
    torch.testing.assert_close(gym_env.sensors.positions, ref.sensors.positions, rtol=0, atol=0)
    assert gym_env.control_interval == cfg.env.control_interval and gym_env.action_bound == cfg.env.action_bound
    assert gym_env.horizon * gym_env.control_dt == pytest.approx(cfg.eval.t_end)
    assert gym_env.divergence_threshold == cfg.env.divergence_threshold
    assert gym_env.divergence_penalty == cfg.env.divergence_penalty
    gen = torch.Generator().manual_seed(0)
    state = torch.randn(5, 64, dtype=torch.float64, generator=gen)
    action = 0.5 * torch.rand(5, 4, generator=gen)
    distance = ref.plant.distance(state)
    torch.testing.assert_close(gym_env.reward_fn(state, action, distance), ref.reward_fn(state, action, distance))
    train_bank = get_system(cfg.env.system).initial_bank(0, cfg.env.scheme).bank
    torch.testing.assert_close(gym_env.initial.bank, train_bank, rtol=0, atol=0)


def test_make_kwargs_override_the_settings():
    env = gymnasium.make("ks_torchrl/KS-E2-v0", horizon=3, action_bound=0.25)
    assert env.action_space.high.tolist() == [0.25] * 4
    env.reset(seed=0)
    flags = [env.step(env.action_space.sample())[3] for _ in range(3)]
    assert flags == [False, False, True]


def test_module_examples_run(monkeypatch):
    """The module docstring's example (tests/test_docstrings.py lists its modules by name)."""
    monkeypatch.setattr(logging.getLogger("torchrl"), "disabled", True)
    result = doctest.testmod(ks_gym, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
