"""The local policy in the ddpg stage: one agent per actuator, TorchRL's losses with the agents' keys."""
import tempfile

import pytest
import torch
from tensordict import TensorDict

from ks_torchrl.agents.ddpg import make_actor_critic, make_buffer
from ks_torchrl.agents.losses import make_loss
from ks_torchrl.envs import make_env
from ks_torchrl.pipeline.checks import RecipeError
from ks_torchrl.pipeline.config import load_config
from ks_torchrl.pipeline.stages import APGStage, DDPGStage, DistillStage


@pytest.mark.parametrize("override, message", [
    (["loss.n_steps=5"], "loss.n_steps=5 is not supported"),
    (["stages=[ddpg,shac]"], "stages=\\['shac'\\] is not supported"),
    (["network.local_window=9"], "network.local_window=9 must be from 1 to the 8 sensors"),
    (["exploration.param_noise=true"], "exploration.param_noise=True is not supported"),
    (["network.actor_hidden=[8,8]", "network.actor_activations=[swish,tanh]"], "one activation for every hidden"),
    (["stages=[distill]", "distill.reflect=0", "distill.state_head=1.0"], "distill.state_head=1.0 is not supported with it"),
    (["stages=[distill]"], "distill.reflect=0.5: the reflection maps the paper's 4 actuators"),
])
def test_what_the_local_policy_does_not_support_is_refused_in_one_line(override, message):
    with pytest.raises(RecipeError, match=message):
        load_config("smoke_local", override)


def test_the_loss_reads_the_agents_keys_and_a_transitions_priority_is_its_largest_agent_error():
    cfg = load_config("smoke_local")
    env = make_env(cfg, batch=4)
    actor, critic = make_actor_critic(cfg, env)
    loss, _ = make_loss(cfg, actor, critic, env)
    assert ("next", "agents", "reward") in loss.in_keys and ("next", "agents", "terminated") in loss.in_keys
    data = env.rollout(5, actor).reshape(-1)
    out = loss(data)
    assert out["loss_value"].isfinite() and out["loss_actor"].isfinite()
    assert data["td_error"].shape == (20, 8)   # one TD error per agent
    buffer = make_buffer(cfg)
    buffer.extend(data.exclude("td_error"))
    sample = buffer.sample(6)   # rows drawn with replacement
    sample["td_error"] = torch.arange(6 * 8, dtype=torch.float32).reshape(6, 8)
    buffer.update_tensordict_priority(sample)
    largest = {int(i): float(e) for i, e in zip(sample["index"], sample["td_error"].amax(1))}   # a repeat: the last
    stored = torch.tensor([buffer.sampler._sum_tree[i] for i in largest])
    expected = (torch.tensor(list(largest.values())) + buffer.sampler._eps) ** buffer.sampler._alpha
    assert torch.allclose(stored, expected, rtol=1e-4)


def test_the_ddpg_stage_trains_the_local_policy_and_its_actor_is_shared():
    cfg = load_config("smoke_local", ["logger.backend=none", "collector.total_frames=80"])
    stage = DDPGStage(cfg, tempfile.mkdtemp(), log=lambda *a: None)
    before = {k: v.clone() for k, v in stage.actor.state_dict().items()}
    stats = stage.train()
    assert stats["frames"] == 80 and stats["updates"] > 0
    after = stage.actor.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)
    wider = stage.actor.module.at(20)   # the trained weights run at another count
    assert torch.allclose(wider(torch.ones(1, 20, 4))[:, :8], stage.actor.module(torch.ones(1, 8, 4)))
    rows = stage.buffer[:]
    assert all(torch.isfinite(v).all() for v in rows.values(True, True) if v.is_floating_point())


def test_the_apg_stage_trains_the_local_policy_through_the_closed_loop():
    cfg = load_config("smoke_local", ["stages=[apg]", "apg.iterations=3", "apg.batch=2", "apg.horizon=1.0",
                                      "apg.validate_every=0", "logger.backend=none"])
    stage = APGStage(cfg, tempfile.mkdtemp(), log=lambda *a: None)
    td = stage.actor(stage.env.reset())   # the closed loop's policy acts as the env's actor on the same readings
    assert torch.equal(stage.algo.policy(td["observation"]), td["agents", "action"].squeeze(-1))
    before = {k: v.clone() for k, v in stage.actor.state_dict().items()}
    stats = stage.train()
    assert stats["iterations"] == 3 and stats["skipped"] == 0
    assert all(not torch.equal(before[k], v) for k, v in stage.actor.state_dict().items())   # every shared weight


def test_the_distill_stage_fits_the_local_policy_to_the_teachers_labels():
    """The shared actor (with the agents' setpoints) regresses on the full-state teacher's labels:
    the closed loop's student is the env's actor, and the fit lowers its error on the labels."""
    cfg = load_config("smoke_local", ["stages=[distill]", "distill.teacher=mpc", "distill.rounds=1",
                                      "distill.starts=4", "distill.steps=6", "distill.fit_updates=60",
                                      "distill.batch=24", "distill.lr=3e-3", "distill.mpc_horizon=0.5",
                                      "distill.mpc_first_iters=3", "distill.mpc_iters=1", "env.target=E2",
                                      "network.local_setpoint=true", "distill.reflect=0", "logger.backend=none"])
    stage = DistillStage(cfg, tempfile.mkdtemp(), log=lambda *a: None)
    td = stage.actor(stage.env.reset())
    assert torch.equal(stage.dagger.policy(td["observation"]), td["agents", "action"].squeeze(-1))
    assert td["agents", "observation"].shape[-1] == 2 * 2 + 2   # 2 frames of its 2 sensors, its setpoint
    stats = stage.train()
    first = stats["history"][0]
    assert stats["pairs"] == 24 and first["r2_after"] > first["r2_before"] + 0.2


def test_a_local_policy_runs_on_another_plant_and_a_dense_one_is_refused(tmp_path):
    from ks_torchrl.cli import main
    from ks_torchrl.pipeline.evaluate import evaluate_policy, load_policy

    cfg = load_config("smoke_local", ["logger.backend=none", "collector.total_frames=80"])
    stage = DDPGStage(cfg, tmp_path, log=lambda *a: None)
    stage.train()
    path = stage.save_policy()
    other, actor, _ = load_policy(path, plant="L22_local")   # 8 actuators on L = 22, sensors at them
    assert (other.env.L, other.env.n_actuators, other.env.frame_stack) == (22.0, 8, 2)
    assert torch.equal(actor.module.state_dict()["net.params.0.weight"], stage.actor.module.state_dict()["net.params.0.weight"])
    result = evaluate_policy(other, actor, n=2, t_end=1.0)
    assert result["n"] == 2 and len(result["final_distance"]) == 2
    with pytest.raises(ValueError, match="plant=smoke_local: the policy's dense actor was trained for 4 actuators"):
        load_policy("E2", plant="smoke_local")
    assert main(["evaluate", f"checkpoint={path}", "plant=L22_local", "n=2", "t_end=1"]) == 0


def test_a_trained_local_critic_loads_into_a_new_one():
    """A compiled run's loss leaves the MultiAgentMLP's parameter-free template (``_empty_net``) in the
    critic's state dict (seen in an L22_local policy file); such a file still loads into a new critic."""
    cfg = load_config("smoke_local")
    env = make_env(cfg, batch=2)
    _, critic = make_actor_critic(cfg, env)
    template = critic.module.net._empty_net.state_dict()
    saved = {**critic.state_dict(), **{f"module.net._empty_net.{k}": torch.zeros(v.shape) for k, v in template.items()}}
    _, fresh = make_actor_critic(cfg, env)
    fresh.load_state_dict(saved)
    assert all(torch.equal(fresh.state_dict()[k], v) for k, v in critic.state_dict().items())
    assert not any("_empty_net" in k for k in fresh.state_dict())


def test_the_pretrain_stage_trains_the_local_actor_on_its_own_plant_and_hands_it_on_at_the_runs_size(tmp_path):
    """``stages: [pretrain, apg]``: the pretrain recipe trains the shared actor at L = 22 with 4 agents in
    ``<run>/pretrain/``; the run's plant (L = 44, 8 agents) starts the apg stage from the same weights."""
    from ks_torchrl.pipeline.evaluate import load_policy
    from ks_torchrl.pipeline.train import train

    small = ["env.L=22.0", "env.N=64", "env.n_actuators=4", "env.n_sensors=4", "collector.total_frames=40"]
    result = train("smoke_local", ["stages=[pretrain,apg]", "pretrain.recipe=smoke_local",
                                   f"pretrain.overrides=[{','.join(small)}]", "apg.iterations=2", "apg.batch=2",
                                   "apg.horizon=0.5", "apg.validate_every=0", "eval.n=2", "eval.t_end=1.0",
                                   f"run_dir={tmp_path}", "logger.backend=none"], log=lambda *a: None)
    run = tmp_path / "smoke_local"
    inner, inner_actor, _ = load_policy(run / "pretrain" / "policy.pt")
    handed, handed_actor, _ = load_policy(run / "policy_pretrain.pt")
    assert (inner.env.L, inner.env.n_actuators, handed.env.L, handed.env.n_actuators) == (22.0, 4, 44.0, 8)
    assert inner_actor.module.n_agents == 4 and handed_actor.module.n_agents == 8
    for key, value in inner_actor.state_dict().items():
        assert torch.equal(value, handed_actor.state_dict()[key])
    assert result["stages"]["pretrain"]["n"] == 2 and result["pretrain_recipe"] == "smoke_local"
    _, final, _ = load_policy(run / "policy.pt")   # the apg stage moved the weights it was handed
    assert any(not torch.equal(v, final.state_dict()[k]) for k, v in handed_actor.state_dict().items())


def test_a_pretrain_recipe_with_another_actor_is_refused_in_one_line():
    with pytest.raises(RecipeError, match="pretrain.recipe='smoke_local' has network.local_window=2; "
                                          "the run's actor has 3"):
        load_config("smoke_local", ["stages=[pretrain]", "pretrain.recipe=smoke_local", "network.local_window=3"])
    with pytest.raises(RecipeError, match="the pretrain stage trains from scratch, so it comes first"):
        load_config("smoke_local", ["stages=[ddpg,pretrain]", "pretrain.recipe=smoke_local"])


def test_a_centred_local_actor_is_exactly_zero_at_the_target_and_is_recentred_on_another_plant():
    """network.center_actor on the local actor: a_i = b tanh(f(o_i) - f(o_i^T)), agent by agent; the
    centre is the plant's (not in the state dict), so a policy carried to another size is centred there."""
    from ks_torchrl.transforms import ActuatorAgents

    cfg = load_config("smoke_local", ["network.center_actor=true", "network.local_window=3"])
    env = make_env(cfg, batch=2)
    actor, _ = make_actor_critic(cfg, env)
    agents = next(t for t in env.transform if isinstance(t, ActuatorAgents))
    net, base = actor.module, env.base_env
    target = agents.agent_observation(base.sensors(base.target).float().repeat(agents.frames))
    assert net(target).abs().max() == 0                       # for random weights
    assert net(target + 0.3).abs().max() > 1e-3                # and not zero elsewhere
    assert "center" not in net.state_dict()
    other = net.at(3, center=torch.zeros(3, target.shape[-1]))
    assert other(torch.zeros(2, 3, target.shape[-1])).abs().max() == 0
    plain = net.at(3)
    assert plain(torch.zeros(2, 3, target.shape[-1])).abs().max() > 0   # an uncentred net's bias
