"""The analytic-policy-gradient trainer: its closed loop is the env's, and it learns through it."""
import math

import pytest
import torch

from ks_torchrl.pipeline.config import RecipeError, load_config
from ks_torchrl.envs import FixedState, PerturbedState, get_system
from ks_torchrl.pipeline.evaluate import run_policy
from ks_torchrl.pipeline.stages import APGStage


def _trainer(tmp_path, *extra):
    cfg = load_config("smoke", ["stages=[apg]", "logger.backend=none", "apg.batch=4", "apg.horizon=5.0",
                                "apg.objective=log_distance",
                                "apg.validate_every=0", *extra])
    return APGStage(cfg, tmp_path, log=lambda *a: None)


@pytest.mark.parametrize("actor_key", ["observation", "state"])
def test_closed_loop_is_the_envs_closed_loop(tmp_path, actor_key):
    # the differentiable loop (sensor history as CatFrames builds it, or the full state for the
    # full-state diagnostic) and the env driven by the same actor give the same distances
    trainer = _trainer(tmp_path, f"network.actor_key={actor_key}")
    start = get_system("ks").initial_bank(1, "sirk3").sample(1, torch.Generator().manual_seed(3))
    distance = trainer.algo.rollout(start.reshape(1, -1), grad=False).distances[:, 1:]
    env_run = run_policy(trainer.cfg, trainer.actor, 1, 5.0, initial=FixedState(start.reshape(-1)))
    torch.testing.assert_close(distance.float(), env_run["distance"][:, 1:], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("broken,actor_key", [(False, "observation"), (True, "observation"), (False, "state")])
def test_apg_learns_only_with_the_gradient_through_the_loop(tmp_path, broken, actor_key, monkeypatch):
    trainer = _trainer(tmp_path, "apg.lr=1e-2", "seed=1", "apg.horizon=10.0", f"network.actor_key={actor_key}")
    near = PerturbedState(get_system("ks").target_state("E2"), amplitude=0.3, max_mode=8)
    trainer.env.base_env.initial = near
    if broken:   # cut the gradient between control steps: the actor only sees one-step effects
        solver = trainer.env.base_env.solver
        advance = solver.advance
        monkeypatch.setattr(solver, "advance", lambda v, n, g=None: advance(v.detach(), n, g))
    fixed = near.sample(8, torch.Generator().manual_seed(0)).reshape(8, -1)

    def score():
        traj = trainer.algo.rollout(fixed, grad=False)
        return float(trainer.algo.loss(traj.distances[:, 1:], traj.actions))

    before = score()
    for _ in range(40):
        trainer.step()
    gain = before - score()
    if broken:
        assert gain < 0.1, gain   # measured: 0.03
    else:
        assert gain > 0.2, gain   # measured: 0.37 (mean log distance) in 40 iterations


def test_apg_recipe_checks():
    with pytest.raises(RecipeError, match="apg.batch=0 must be positive"):
        load_config("smoke", ["stages=[apg]", "apg.batch=0"])
    with pytest.raises(RecipeError, match="the apg stage uses the model, which has no sensor noise"):
        load_config("smoke", ["stages=[apg]", "env.sensor_noise=0.05"])   # refused before any training


def test_apg_starts_from_a_policy_file(tmp_path):
    first = _trainer(tmp_path / "a", "seed=3")
    path = first.save_policy()
    second = _trainer(tmp_path / "b", "seed=4", f"apg.init={path}")
    for (name, p), q in zip(first.actor.state_dict().items(), second.actor.state_dict().values()):
        assert torch.equal(p, q), name
    fresh = _trainer(tmp_path / "c", "seed=4")
    assert not all(torch.equal(p, q) for p, q in zip(first.actor.state_dict().values(),
                                                     fresh.actor.state_dict().values()))
    with pytest.raises(ValueError, match="apg.init=.*do not fit"):
        _trainer(tmp_path / "d", f"apg.init={path}", "network.actor_hidden=[8,8]")


def test_apg_soft_time_objective_counts_steps_above_the_success_distance(tmp_path):
    trainer = _trainer(tmp_path, "apg.objective=soft_time", "apg.tau=0.05", "env.action_cost=0")
    far, near = torch.full((2, 10), 1.0), torch.full((2, 10), 0.01)
    zero = torch.zeros(2, 10, 4)
    # one step in ten above 0.1: the count term is about a tenth of the all-above value
    mixed = near.clone()
    mixed[:, 0] = 1.0
    f, n, m = (float(trainer.algo.loss(d, zero)) for d in (far, near, mixed))
    assert f > m > n
    assert abs((m - n) - 0.1 * (f - n)) < 0.01
    # all-above against all-below: one count of every step plus a tenth of the log-distance gap
    # (the log-distance objective alone gives the whole gap, 4.5)
    assert abs((f - n) - (1 + 0.1 * (math.log(1.001) - math.log(0.011)))) < 0.01
    with pytest.raises(RecipeError, match="apg.objective='time'"):
        load_config("smoke", ["stages=[apg]", "apg.objective=time"])


def test_ddpg_then_apg_finetune_keeps_both_policies(tmp_path):
    from ks_torchrl.pipeline.checkpoint import POLICY_FORMAT, load_checked
    from ks_torchrl.pipeline.train import train

    result = train("smoke", [f"run_dir={tmp_path}", "logger.backend=none", "stages=[ddpg,apg]",
                             "apg.iterations=3", "apg.batch=2", "apg.horizon=2.0", "apg.lr=1e-2",
                             "apg.validate_every=0"], log=lambda *a: None)
    run = tmp_path / "smoke"
    ddpg = load_checked(run / "policy_ddpg.pt", POLICY_FORMAT)["actor"]
    tuned = load_checked(run / "policy.pt", POLICY_FORMAT)["actor"]
    assert result["ddpg"]["n"] == result["n"] == 3 and result["apg_iterations"] == 3
    assert result["updates"] > 0 and not all(torch.equal(ddpg[k], tuned[k]) for k in ddpg)


def test_finetune_needs_what_apg_models():
    with pytest.raises(RecipeError, match="the apg stage uses the model, which has no sensor noise"):
        load_config("E1_sensors", ["env.sensor_noise=0.05"])
    # the full-state diagnostic (E1's teacher): DDPG and its APG fine-tuning on a state actor
    for teacher in ("E1_state", "E2_state", "E3_state"):
        cfg, sensors = load_config(teacher), load_config(teacher.replace("_state", "_sensors"))
        assert cfg.network.actor_key == "state" and cfg.env.target == teacher[:2]
        assert list(cfg.stages) == list(sensors.stages) == (["ddpg"] if teacher == "E2_state" else ["ddpg", "apg"])
        assert cfg.apg == sensors.apg and cfg.env.action_cost == sensors.env.action_cost   # only what the actor reads differs
    with pytest.raises(RecipeError, match="the distill stage trains the sensor actor"):
        load_config("E1", ["stages=[distill]", "network.actor_key=state", "distill.labels=E1"])
