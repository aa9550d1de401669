"""SHAC: its windows continue one trajectory, its value targets are TD(lambda) returns, its
soft-time reward is the objective of each step, it learns through the loop (and not with the
gradient cut), and a stopped run resumes exactly."""
import pytest
import torch

from ks_torchrl.agents.networks import make_critic
from ks_torchrl.agents.shac import SHAC, make_value
from ks_torchrl.envs import KuramotoSivashinskyEnv, PerturbedState, get_system
from ks_torchrl.pipeline.config import RecipeError, load_config
from ks_torchrl.pipeline.stages import SHACStage
from ks_torchrl.plant import closed_loop, frame_histories, soft_time


def _trainer(tmp_path, *extra):
    cfg = load_config("smoke", ["stages=[shac]", "logger.backend=none", "shac.batch=8", "shac.horizon=1.0",
                                "shac.validate_every=0", "shac.warmup=0", "shac.iterations=100",
                                "shac.value_updates=4", "shac.value_batch=64", *extra])
    return SHACStage(cfg, tmp_path, log=lambda *a: None)


def test_windows_continue_one_closed_loop(tmp_path):
    # two windows with the frame history carried over are the same loop as one long window
    trainer = _trainer(tmp_path)
    plant, actor, frames = trainer.algo.plant, trainer.actor.module, trainer.cfg.env.frame_stack
    near = PerturbedState(get_system("ks").target_state("E2"), amplitude=0.5, max_mode=8)
    start = near.sample(3, torch.Generator().manual_seed(2)).reshape(3, -1)
    whole = closed_loop(plant, start, 10, policy=actor, frames=frames)
    hist = frame_histories(whole.observations, frames)
    first = closed_loop(plant, start, 6, policy=actor, frames=frames)
    second = closed_loop(plant, first.states[:, -1], 4, policy=actor, frames=frames,
                         history=frame_histories(first.observations, frames)[:, -1])
    torch.testing.assert_close(second.states, whole.states[:, 6:])
    torch.testing.assert_close(frame_histories(second.observations, frames, hist[:, 6]), hist[:, 6:])
    with pytest.raises(ValueError, match="history must have shape"):
        closed_loop(plant, start, 2, policy=actor, frames=frames, history=hist[:2, 0])


def test_value_targets_are_lambda_returns(tmp_path):
    # TorchRL's estimator, as wired here, gives G_t = r_t + gamma [(1 - lambda) V(s_t+1) + lambda G_t+1]
    trainer = _trainer(tmp_path, "shac.gamma=0.9", "shac.lmbda=0.7")
    shac = trainer.algo
    b, k = 2, 5
    states = torch.randn(b, k + 1, 64, dtype=torch.float64)
    hist = torch.randn(b, k + 1, shac.frames * 4)
    r = torch.randn(b, k, dtype=torch.float64)
    _, target = shac.td_targets(states, hist, r)
    with torch.no_grad():
        v = shac.target_value.module(*shac.value_inputs(states, hist))[..., 0].double()   # (b, k+1)
    g = r[:, -1] + 0.9 * v[:, -1]
    expected = [g]
    for t in range(k - 2, -1, -1):
        g = r[:, t] + 0.9 * ((1 - 0.7) * v[:, t + 1] + 0.7 * g)
        expected.insert(0, g)
    torch.testing.assert_close(target.reshape(b, k).double(), torch.stack(expected, 1), rtol=1e-5, atol=1e-5)


def test_the_soft_time_reward_is_the_objective_of_each_step():
    plant = KuramotoSivashinskyEnv(target="E2").plant
    actor = torch.nn.Sequential(torch.nn.Linear(64, 4), torch.nn.Tanh())
    value = make_value(make_critic(64, 4, in_keys=["state"]), actor, "state")
    shac = SHAC(plant, actor, value, lambda n: plant.target.expand(n, -1), reward="soft_time",
                policy_input="state", success_distance=0.2, tau=0.5)
    d = torch.tensor([[0.05, 0.2, 0.5], [1.0, 2.0, 1e-4]], dtype=torch.float64)
    expected = [[-float(soft_time(x.reshape(1), 0.2, 0.5)) for x in row] for row in d]
    assert shac.rewards(None, None, d).tolist() == expected


@pytest.mark.parametrize("broken", [False, True])
def test_shac_learns_only_with_the_gradient_through_the_loop(tmp_path, broken, monkeypatch):
    trainer = _trainer(tmp_path, "shac.actor_lr=1e-2", "seed=1", "shac.horizon=2.5", "env.horizon=40")
    near = PerturbedState(get_system("ks").target_state("E2"), amplitude=0.3, max_mode=8)
    trainer.env.base_env.initial = near
    shac = trainer.algo
    if broken:   # cut the gradient between control steps: the actor only sees one-step effects
        solver = trainer.env.base_env.solver
        advance = solver.advance
        monkeypatch.setattr(solver, "advance", lambda v, n, g=None: advance(v.detach(), n, g))
    fixed = near.sample(8, torch.Generator().manual_seed(0)).reshape(8, -1)

    def cost():   # mean log distance over 10 time units from fixed starts
        traj = closed_loop(shac.plant, fixed, 40, policy=trainer.actor.module, frames=shac.frames)
        return float(torch.log(traj.distances[:, 1:] + 1e-3).mean())

    before = cost()
    for _ in range(40):
        trainer.step()
    gain = before - cost()
    if broken:
        assert gain < 0.2, gain   # measured: 0.07
    else:
        assert gain > 0.35, gain   # measured: 0.64 (mean log distance) in 40 iterations


def test_a_diverged_trajectory_does_not_stop_the_others_from_learning(tmp_path):
    trainer = _trainer(tmp_path, "seed=3")
    shac = trainer.algo
    shac._ensure_started()
    shac.states[0] = 1e150   # this row's window overflows
    before = {k: v.clone() for k, v in trainer.actor.state_dict().items()}
    stats = shac.step()
    assert shac.iterations == 1 and shac.skipped == 0 and stats["loss"] == stats["loss"]   # a finite step
    assert not all(torch.equal(v, trainer.actor.state_dict()[k]) for k, v in before.items())
    assert torch.isfinite(shac.states).all() and shac.resets >= 1   # the diverged row started again


def test_shac_value_warmup_leaves_the_actor_and_learns_the_value(tmp_path):
    # with the actor fixed, the value's TD(lambda) regression approaches the Monte-Carlo return
    trainer = _trainer(tmp_path, "shac.gamma=0.9", "seed=2", "shac.value_updates=8", "env.horizon=40")
    near = PerturbedState(get_system("ks").target_state("E2"), amplitude=0.3, max_mode=8)
    trainer.env.base_env.initial = near
    shac = trainer.algo
    fixed = near.sample(16, torch.Generator().manual_seed(0)).reshape(16, -1)
    with torch.no_grad():
        traj = closed_loop(shac.plant, fixed, 80, policy=trainer.actor.module, frames=shac.frames)
        r = shac.rewards(traj.states[:, 1:], traj.actions, traj.distances[:, 1:])
        ret = (r * 0.9 ** torch.arange(80, dtype=r.dtype)).sum(-1)          # gamma^80 ~ 2e-4: the whole return
        first = frame_histories(traj.observations, shac.frames)[:, 0]

    def error():
        with torch.no_grad():
            return float((shac.value.module(*shac.value_inputs(fixed, first))[..., 0].double() - ret).abs().mean())

    actor = {k: v.clone() for k, v in trainer.actor.state_dict().items()}
    before = error()
    for _ in range(40):
        shac.step(train_actor=False)
    assert all(torch.equal(v, trainer.actor.state_dict()[k]) for k, v in actor.items())
    assert shac.iterations == 0
    assert error() < 0.3 * before, (before, error())   # measured: 1.40 -> 0.23


def test_shac_resumes_exactly(tmp_path):
    a = _trainer(tmp_path / "a", "seed=5", "shac.iterations=4", "shac.warmup=1")
    a.train()
    b = _trainer(tmp_path / "b", "seed=5", "shac.iterations=4", "shac.warmup=1")
    for _ in range(2):
        b.step()
        b.loop_iteration += 1
    path = b.save_checkpoint()
    c = _trainer(tmp_path / "b", "seed=5", "shac.iterations=4", "shac.warmup=1")
    from ks_torchrl.pipeline.checkpoint import TRAINING_FORMAT, load_checked
    c.load_state_dict(load_checked(path, TRAINING_FORMAT))
    c.train()
    for (name, p), q in zip(a.actor.state_dict().items(), c.actor.state_dict().values()):
        torch.testing.assert_close(p, q, msg=name)
    for (name, p), q in zip(a.algo.value.state_dict().items(), c.algo.value.state_dict().values()):
        torch.testing.assert_close(p, q, msg=name)


def test_shac_recipe_checks():
    for overrides, message in ((["shac.reward=time"], "shac.reward='time' is not valid"),
                               (["shac.warmup=500"], "shac.warmup=500 leaves none"),
                               (["shac.lmbda=1.5"], r"shac.lmbda=1.5 must be in \[0, 1\]"),
                               # SHAC takes its settings as given: the recipe check is the only one
                               (["shac.target_alpha=-0.1"], r"shac.target_alpha=-0.1 must be in \[0, 1\]"),
                               (["shac.horizon=0"], r"shac.horizon=0(\.0)? must be positive"),
                               (["shac.value_batch=0"], "shac.value_batch=0 must be positive"),
                               (["env.horizon=0"], "env.horizon=0 must be positive"),
                               (["network.critic_keys=[state]"], "must include the actor's input"),
                               (["env.sensor_noise=0.05"], "the shac stage uses the model, which has no sensor noise"),
                               (["shac.init=no/such.pt"], "no such policy file or shipped policy"),
                               (["stages=[shac,ddpg]"], "the ddpg stage trains from scratch, so it comes first")):
        with pytest.raises(RecipeError, match=message):
            load_config("smoke", ["stages=[shac]", *overrides])
    with pytest.raises(RecipeError, match=r"shac.finetune is now a stage: write stages=\[ddpg,shac\]"):
        load_config("E1", ["shac.finetune=true"])
    load_config("E1_sensors", ["stages=[ddpg,shac]", "network.actor_key=state"])
    load_config("E1", ["stages=[shac]", "shac.init=seeds/E1_1"])   # a shipped policy by its name


def test_ddpg_then_shac_finetune_keeps_both_policies(tmp_path):
    from ks_torchrl.pipeline.checkpoint import POLICY_FORMAT, load_checked
    from ks_torchrl.pipeline.train import train

    result = train("smoke", [f"run_dir={tmp_path}", "logger.backend=none", "stages=[ddpg,shac]",
                             "shac.iterations=3", "shac.warmup=1", "shac.batch=2", "shac.horizon=1.0",
                             "shac.validate_every=0", "shac.value_updates=2"], log=lambda *a: None)
    run = tmp_path / "smoke"
    ddpg = load_checked(run / "policy_ddpg.pt", POLICY_FORMAT)["actor"]
    tuned = load_checked(run / "policy.pt", POLICY_FORMAT)["actor"]
    assert result["ddpg"]["n"] == result["n"] and result["shac_iterations"] == 2
    assert not all(torch.equal(ddpg[k], tuned[k]) for k in ddpg)
