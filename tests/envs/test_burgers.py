"""The reaction-Burgers env and the system registry the pipeline builds envs from."""
import math

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from ks_torchrl.envs import make_env
from ks_torchrl.agents.linear import LinearModel, LQRPolicy
from ks_torchrl.pipeline.config import RecipeError, load_config
from ks_torchrl.envs import BurgersEnv, SYSTEMS, System, get_system, register_system
from ks_torchrl.envs.burgers import burgers_solver, settled_states


def test_specs_and_zero_target():
    env = BurgersEnv(batch_size=[3])
    check_env_specs(env)
    assert env.target.abs().max() == 0
    with pytest.raises(ValueError, match="valid targets: E0"):
        BurgersEnv(target="E2")


def test_mode_one_grows_at_the_reaction_rate():
    solver = burgers_solver()
    x = solver.grid.x.to(torch.float64)
    eps = 1e-7
    v = solver.advance(eps * torch.cos(x), int(round(4.0 / solver.dt)))
    rate = math.log(float(v.pow(2).mean().sqrt()) / (eps / math.sqrt(2))) / 4.0
    assert rate == pytest.approx(0.35 - 0.1, rel=1e-3)


def test_settled_states_are_steady_shocks():
    bank = settled_states(seed=1).bank
    solver = burgers_solver()
    rms = bank.pow(2).mean(-1).sqrt()
    assert float(rms.min()) > 0.5 and float(rms.max() - rms.min()) < 1e-2
    residual = solver.rhs(bank[:4]).pow(2).mean(-1).sqrt() / rms[:4]
    assert float(residual.max()) < 1e-3
    assert not torch.equal(settled_states(seed=0).bank[0], bank[0])


def test_lqr_holds_zero_from_the_shock():
    env = BurgersEnv(batch_size=[4], initial_seed=1)
    env.set_seed(0)
    d = env.rollout(200, LQRPolicy(LinearModel.from_env(env)))["next", "distance"][..., 0]
    assert d[:, 0].min() > 0.5 and d[:, -1].max() < 0.01


def test_recipes_pick_the_system_and_check_its_targets():
    cfg = load_config("burgers")
    env = make_env(cfg, batch=2)
    assert isinstance(env.base_env, BurgersEnv)
    with pytest.raises(RecipeError, match="env.target='E2' is not valid; valid values: E0"):
        load_config("burgers", ["env.target=E2"])
    with pytest.raises(RecipeError, match="env.system='heat'.*burgers, kolmogorov, ks"):
        load_config("smoke", ["env.system=heat"])
    with pytest.raises(ValueError, match="unknown system 'heat'"):
        get_system("heat")


def test_register_system_makes_a_new_name_valid():
    ks = SYSTEMS["ks"]
    register_system("ks_copy", System(ks.env_class, ("E2",), ks.target_state, ks.initial_bank))
    try:
        cfg = load_config("smoke", ["env.system=ks_copy"])
        assert make_env(cfg, batch=2).base_env.target_name == "E2"
        with pytest.raises(TypeError):
            register_system("bad", object())
    finally:
        SYSTEMS.pop("ks_copy")
