"""AsymmetricTD3Loss: TorchRL's TD3 with a critic that also reads the full state."""
import torch
from torchrl.objectives import TD3Loss

from ks_torchrl.agents.ddpg import make_actor_critic
from ks_torchrl.agents.losses import AsymmetricTD3Loss, make_loss
from ks_torchrl.envs import make_env
from ks_torchrl.pipeline.config import load_config


def _setup():
    cfg = load_config("E2_sensors", ["loss.algorithm=td3", "env.num_envs=4",   # critic_keys: observation, state
                                   "env.compile_gradient=false"])   # eager: the compilation is tested in solver/
    env = make_env(cfg, seed=0)
    actor, critic = make_actor_critic(cfg, env)
    loss, _ = make_loss(cfg, actor, critic, env)
    td = env.rollout(3, actor, break_when_any_done=False).reshape(-1)
    return actor, critic, loss, td


def test_critic_gets_the_state_in_both_losses():
    actor, critic, loss, td = _setup()
    assert isinstance(loss, AsymmetricTD3Loss) and ("next", "state") in loss.in_keys
    torch.manual_seed(0)
    base = loss(td.clone())
    other = td.clone()
    other["state"] = other["state"] + 1.0       # the actor's inputs unchanged: only the critic can see this
    other["next", "state"] = other["next", "state"] + 1.0
    torch.manual_seed(0)
    moved = loss(other)
    assert not torch.allclose(base["loss_actor"], moved["loss_actor"])
    assert not torch.allclose(base["target_value"], moved["target_value"])
    # TorchRL's own TD3Loss drops the state before the critic's pass: the reason for the subclass
    plain = TD3Loss(actor, critic, action_spec=make_env(load_config("E2_sensors", ["env.num_envs=4"])).action_spec_unbatched)
    try:
        plain.actor_loss(td.clone())
        dropped = False
    except KeyError:
        dropped = True
    assert dropped


def test_a_step_on_the_actor_loss_moves_the_policy():
    actor, _, loss, td = _setup()
    obs = td.select("observation").clone()
    before = actor(obs.clone())["action"].detach()
    params = list(loss.actor_network_params.values(True, True))
    opt = torch.optim.SGD(params, lr=1.0)
    loss(td.clone())["loss_actor"].backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in params)
    opt.step()
    after = actor(obs.clone())["action"].detach()
    assert not torch.allclose(before, after)    # the loss trains the parameters the policy runs with


def test_td3_trains_with_the_asymmetric_critic(tmp_path):
    from ks_torchrl.pipeline.train import train

    result = train("smoke", [f"run_dir={tmp_path}", "logger.backend=none", "loss.algorithm=td3"], log=lambda *a: None)
    assert result["updates"] > 0 and result["n"] == 3


def test_delayed_actor_steps_leave_the_actor_alone(tmp_path):
    """TD3's policy delay: on the updates without the actor loss the actor does not move, even
    though Adam has momentum from the earlier actor steps."""
    from ks_torchrl.pipeline.stages import DDPGStage

    cfg = load_config("smoke", [f"run_dir={tmp_path}", "logger.backend=none", "loss.algorithm=td3"])
    trainer = DDPGStage(cfg, tmp_path, log=lambda *a: None)
    env = make_env(cfg, seed=0)
    with torch.no_grad():
        batch = env.rollout(8, trainer.actor, break_when_any_done=False).reshape(-1)
    trainer.update_fn(batch.clone(), True)        # an actor step: Adam now has actor momentum
    actor = [p.detach().clone() for p in trainer.optimizer.param_groups[0]["params"]]
    critic = [p.detach().clone() for p in trainer.optimizer.param_groups[1]["params"]]
    trainer.update_fn(batch.clone(), False)       # a critic-only step
    assert all(torch.equal(a, p) for a, p in zip(actor, trainer.optimizer.param_groups[0]["params"]))
    assert not all(torch.equal(c, p) for c, p in zip(critic, trainer.optimizer.param_groups[1]["params"]))
