"""The distill stage: recipe checks, the labels file, resume after a stop, the APG fine-tuning stage."""
import json
import signal
import sys

import pytest
import torch

import forkserver

from ks_torchrl.pipeline.checkpoint import TRAINING_FORMAT, load_checked
from ks_torchrl.pipeline.config import RecipeError, load_config, teacher_config
from ks_torchrl.pipeline.labels import load_labels
from ks_torchrl.pipeline.shipped import shipped_labels
from ks_torchrl.pipeline.stages import DistillStage
from ks_torchrl.pipeline.run import RunFolder

CLI = [sys.executable, "-m", "ks_torchrl.cli"]
TINY = ["stages=[distill]", "distill.starts=2", "distill.steps=3", "distill.fit_updates=4",
        "distill.mpc_horizon=0.5", "distill.mpc_first_iters=2", "distill.mpc_iters=1", "logger.backend=none"]


def _cfg(tmp_path, *extra):
    return load_config("smoke", [*TINY, f"run_dir={tmp_path}", *extra])


@pytest.mark.parametrize("override, message", [
    ("distill.rounds=0", "distill.rounds=0 needs distill.labels"),
    ("distill.beta=1.5", "distill.beta=1.5 must be in"),
    ("distill.starts=0", "distill.starts=0 must be positive"),
    ("distill.mpc_objective=fast", "distill.mpc_objective='fast' is not valid"),
    ("env.sensor_noise=0.1", "the distill stage uses the model, which has no sensor noise"),
    ("distill.teacher=lqx", "distill.teacher"),
    ("distill.state_head=-1", "distill.state_head=-1"),
])
def test_bad_distill_settings_fail_before_training(override, message):
    with pytest.raises(RecipeError, match=message):
        load_config("smoke", [*TINY, override])


def test_labels_written_by_a_run_are_fitted_by_the_next(tmp_path):
    cfg = _cfg(tmp_path / "a", "distill.rounds=2")
    stats = DistillStage(cfg, RunFolder.new(cfg), log=lambda *a: None).train()
    assert stats["rounds"] == 2 and stats["pairs"] == 2 * 2 * 3
    labels = tmp_path / "a" / "smoke" / "labels.pt"
    n_obs = 4 * cfg.env.frame_stack
    data = load_labels(str(labels), n_obs, 4)
    assert data.batch_size == torch.Size([12]) and torch.isfinite(data["action"]).all()
    assert data["action"].abs().max() <= cfg.env.action_bound
    # rounds=0: the given labels only, no teacher call
    cfg2 = _cfg(tmp_path / "b", "distill.rounds=0", f"distill.labels={labels}")
    trainer = DistillStage(cfg2, RunFolder.new(cfg2), log=lambda *a: None)
    out = trainer.train()
    assert out["pairs"] == 12 and out["updates"] == 4 and trainer.teacher.stats["steps"] == 0
    # labels of another actor's size: one line naming it
    with pytest.raises(ValueError, match="the recipe's actor has 8 and 4"):
        load_labels(str(labels), 8, 4)
    with pytest.raises(ValueError, match="no such labels file"):
        load_labels(str(tmp_path / "missing.pt"), n_obs, 4)


@pytest.mark.parametrize("head", [[], ["distill.state_head=0.5"],
                                  ["distill.state_head=0.5", "network.memory=gru", "network.memory_size=8"]],
                         ids=["actor", "with_state_head", "recurrent_with_state_head"])
def test_stop_after_a_round_and_resume_equals_an_uninterrupted_run(tmp_path, head):
    whole_cfg = _cfg(tmp_path / "whole", "distill.rounds=2", *head)
    whole = DistillStage(whole_cfg, RunFolder.new(whole_cfg), log=lambda *a: None)
    whole.train()

    class StopAfterFirst:
        requested, signum, name = True, signal.SIGTERM, "SIGTERM"
    cfg = _cfg(tmp_path / "cut", "distill.rounds=2", *head)
    run = RunFolder.new(cfg)
    from ks_torchrl.pipeline.faults import Interrupted
    with pytest.raises(Interrupted, match="after distillation round 1/2"):
        DistillStage(cfg, run, log=lambda *a: None, stop=StopAfterFirst()).train()
    ckpt = load_checked(run.path / "checkpoints" / "distill.pt", TRAINING_FORMAT)
    resumed = DistillStage(cfg, run, log=lambda *a: None)
    resumed.load_state_dict(ckpt)
    stats = resumed.train()
    assert stats["rounds"] == 2 and stats["pairs"] == whole.dagger.labelled == 2 * 2 * 3
    for key, value in whole.actor.state_dict().items():
        torch.testing.assert_close(resumed.actor.state_dict()[key], value, msg=key)
    if head:   # the head, its stored states and what it knows came back too
        for key, value in whole.state_head.state_dict().items():
            torch.testing.assert_close(resumed.state_head.state_dict()[key], value, msg=key)
        assert resumed.dagger.label_pairs()["state"].shape == (stats["pairs"], whole.plant.grid_size)
        assert resumed.history[-1]["state_r2"] == whole.history[-1]["state_r2"] is not None
    with pytest.raises(RecipeError, match="distill.state_head=0.5 needs the states of the rounds. trajectories"):
        _cfg(tmp_path, "distill.state_head=0.5", "distill.labels=E1")
    with pytest.raises(RecipeError, match="network.memory=gru needs the states of the rounds. trajectories"):
        _cfg(tmp_path, "network.memory=gru", "distill.labels=E1")


def test_distill_then_apg_through_the_command_keeps_both_policies(tmp_path):
    proc = forkserver.run(CLI + ["train", "recipe=smoke", *TINY, "distill.rounds=1", "stages=[distill,apg]",
                                 "apg.iterations=2", "apg.batch=2", "apg.horizon=0.5", f"run_dir={tmp_path}", "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout)
    run = tmp_path / "smoke"
    assert (run / "policy_distill.pt").is_file() and (run / "policy.pt").is_file() and (run / "labels.pt").is_file()
    assert result["distill"]["policy"] == "policy_distill.pt" and result["apg_iterations"] == 2
    assert result["distill_rounds"][0]["pairs"] == 6


def test_shipped_labels_load_by_target_name_and_hold_bounded_teacher_actions():
    for target in ("E1", "E3"):
        assert shipped_labels(target) is not None, target
        cfg = load_config(target)
        data = load_labels(target, 4 * cfg.env.frame_stack, 4)
        assert len(data) == 5 * 64 * 80 and torch.isfinite(data["observation"]).all()
        assert data["action"].abs().max() <= cfg.env.action_bound and data["action"].std() > 0.05
    assert shipped_labels("E2") is None


def test_resume_through_the_command_finds_the_distillation_checkpoint(tmp_path):
    """``train(resume=)`` of a distillation finds ``distill.pt`` (no ``latest.pt`` exists), and a
    labels-only distillation followed by APG resumes with its fitted actor, not a fresh one."""
    from ks_torchrl.pipeline.train import train
    first = train("smoke", [*TINY, "distill.rounds=1", f"run_dir={tmp_path / 'a'}"], log=lambda *a: None)
    run = tmp_path / "a" / "smoke"
    assert not (run / "checkpoints" / "latest.pt").exists() and (run / "checkpoints" / "distill.pt").is_file()
    again = train("smoke", [f"resume={run}"], log=lambda *a: None)
    assert again["distill_pairs"] == first["distill_pairs"] == 6
    labels = run / "labels.pt"
    args = [*TINY, "distill.rounds=0", f"distill.labels={labels}", "stages=[distill,apg]", "apg.iterations=2",
            "apg.batch=2", "apg.horizon=0.5", "apg.validate_every=1", f"run_dir={tmp_path / 'b'}"]
    whole = train("smoke", args, log=lambda *a: None)
    resumed = train("smoke", [f"resume={tmp_path / 'b' / 'smoke'}"], log=lambda *a: None)
    assert whole["distill"]["updates"] == resumed["distill"]["updates"] == 4
    assert resumed["distill"]["final_distance"] == whole["distill"]["final_distance"]


def _state_policy(tmp_path, target="E2"):
    """A full-state actor's policy file (untrained weights: the labels are what it computes)."""
    from ks_torchrl.agents.ddpg import make_actor_critic
    from ks_torchrl.envs.make import make_env
    from ks_torchrl.pipeline.checkpoint import save_policy_file
    cfg = load_config("smoke", ["network.actor_key=state", f"env.target={target}", "logger.backend=none"])
    actor, critic = make_actor_critic(cfg, make_env(cfg, batch=1, train=False))
    path = tmp_path / f"state_{target}.pt"
    save_policy_file(path, cfg, actor, critic, "test", 0, 0)
    return path, actor


def test_a_policy_teacher_labels_each_visited_state_with_its_action_on_the_state(tmp_path):
    from ks_torchrl.agents.dagger import DAgger, PolicyTeacher
    path, teacher_actor = _state_policy(tmp_path)
    cfg = _cfg(tmp_path, "distill.rounds=1", f"distill.teacher={path}")
    stage = DistillStage(cfg, RunFolder.new(cfg), log=lambda *a: None)
    assert isinstance(stage.teacher, PolicyTeacher)
    stats = stage.train()
    assert stats["pairs"] == 2 * 3 and stage.teacher.stats["steps"] == 3
    # the labels are the teacher's actions on the true states (DAgger storing the states)
    dagger = DAgger(stage.plant, stage.actor.module, stage.teacher, frames=cfg.env.frame_stack, batch_size=4)
    starts = stage.plant.target.expand(3, -1) + 0.2 * torch.randn(3, stage.plant.grid_size, dtype=stage.plant.dtype)
    dagger.collect(starts, steps=4, beta=0.0)
    pairs = dagger.pairs()
    expected = teacher_actor.module(pairs["state"]).clamp(-cfg.env.action_bound, cfg.env.action_bound)
    torch.testing.assert_close(pairs["action"], expected)
    assert pairs["action"].abs().amax() > 0   # not the centred actor's zero at the target


def test_a_teacher_of_another_target_or_a_sensor_policy_is_refused_in_one_line(tmp_path):
    path, _ = _state_policy(tmp_path, target="E1")
    with pytest.raises(RecipeError, match="has env.target='E1'; this recipe needs 'E2'"):
        DistillStage(_cfg(tmp_path, f"distill.teacher={path}"), RunFolder.new(_cfg(tmp_path)), log=lambda *a: None)
    with pytest.raises(RecipeError, match="has network.actor_key='observation'; this recipe needs 'state'"):
        cfg = _cfg(tmp_path, "distill.teacher=E2")
        DistillStage(cfg, RunFolder.new(cfg), log=lambda *a: None)


def test_the_e1_recipe_trains_its_teacher_or_distils_the_shipped_teacher_of_its_seed():
    from ks_torchrl.pipeline.evaluate import load_policy
    cfg = load_config("E1", ["seed=5"])   # any seed: the teacher stage trains its teacher
    assert list(cfg.stages) == ["teacher", "distill", "apg"] and teacher_config(cfg).seed == 5
    for seed in (0, 1, 2):   # the fast path: a shipped teacher named drops the teacher stage
        cfg = load_config("E1", [f"seed={seed}", f"distill.teacher=seeds/E1_state_{seed}"])
        assert list(cfg.stages) == ["distill", "apg"]
        tcfg, actor, _ = load_policy(cfg.distill.teacher)
        assert (tcfg.network.actor_key, tcfg.env.target, tcfg.seed) == ("state", "E1", seed)
        assert actor.module.body[0].in_features == 64   # the full state, not the sensors
    with pytest.raises(RecipeError, match="distill.teacher='seeds/E1_state_9': no such policy file"):
        load_config("E1", ["distill.teacher=seeds/E1_state_9"])


def test_the_proportional_teacher_in_a_box_labels_each_source_with_its_own_error_and_a_round_runs(tmp_path):
    """distill.teacher=proportional on the Kolmogorov smoke plant: label_i = -k (y_i - y_i*) read from the
    state's probes (clipped to the bound in the round), and one DAgger round in the box fills the buffer."""
    cfg = load_config("smoke_kolmogorov", [*TINY, f"run_dir={tmp_path}", "distill.teacher=proportional",
                                           "distill.proportional_gain=2", "distill.reflect=0", "distill.rounds=1",
                                           "network.center_actor=true"])
    stage = DistillStage(cfg, RunFolder.new(cfg), log=lambda *a: None)
    plant = stage.plant
    v = plant.target[None] + 0.3 * torch.randn(3, *plant.state_shape, dtype=plant.dtype,
                                                 generator=torch.Generator().manual_seed(0))
    y, y_target = plant.observe(v), plant.observe(plant.target[None])
    assert torch.allclose(stage.teacher.act(v).double(), -2.0 * (y - y_target), atol=1e-5)
    assert stage.teacher.act(plant.target[None]).abs().max() == 0
    stats = stage.train()
    assert len(stage.dagger.buffer) == 2 * 3 and stats["rounds"] == 1
