"""Actor layouts: the centred actor is exactly zero at the target and keeps it an equilibrium."""
import torch

from ks_torchrl.agents.ddpg import make_actor_critic
from ks_torchrl.envs import make_env
from ks_torchrl.agents.networks import CenteredAtTarget, make_actor_net
from ks_torchrl.pipeline.config import load_config
from ks_torchrl.envs import FixedState


def test_centred_actor_is_zero_at_the_target_only():
    torch.manual_seed(0)
    center = torch.randn(12)
    net = make_actor_net(12, 4, center=center)
    assert isinstance(net, CenteredAtTarget)
    assert net(center).abs().max() == 0
    assert net(center + 0.1).abs().max() > 1e-3
    assert net(torch.randn(100, 12)).abs().max() < 0.5


def test_target_stays_an_equilibrium_of_the_closed_loop():
    cfg = load_config("E2_sensors", ["network.center_actor=true", "env.compile_gradient=false"])   # eager
    env = make_env(cfg, batch=2, train=False, include_state=True, divergence_threshold=1e6,
                   initial=FixedState(env_target := make_env(cfg, batch=1).base_env.target.clone()))
    actor, _ = make_actor_critic(cfg, env)
    d = env.rollout(40, actor)["next", "distance"]
    # float32 sensors and round-off only: the plant stays on E2 for 10 time units
    assert d.max() < 1e-4 and env_target.abs().max() > 1
    plain, _ = make_actor_critic(load_config("E2_sensors", ["network.center_actor=false", "env.compile_gradient=false"]), env)
    assert env.rollout(40, plain)["next", "distance"].max() > 1e-3


def test_full_state_actor_reads_the_state_and_is_centred_on_the_target_state():
    """``network.actor_key=state``: the controller sees the 64 grid values (a full-information
    reference for the sensor-based actor), centred so that the target stays an equilibrium."""
    cfg = load_config("E2_sensors", ["network.actor_key=state", "network.center_actor=true", "env.compile_gradient=false"])
    target = make_env(cfg, batch=1).base_env.target.clone()
    env = make_env(cfg, batch=2, train=False, divergence_threshold=1e6, initial=FixedState(target))
    assert "state" in env.observation_spec.keys()
    actor, _ = make_actor_critic(cfg, env)
    assert actor.in_keys == ["state"] and actor.module.body[0].in_features == 64
    assert env.rollout(40, actor)["next", "distance"].max() < 1e-4
