"""The recipe's stages: the list, the refused old flags, the runner's files, and run folders of the
older layout (``checkpoints/latest.pt`` and ``apg.pt``, the stages chosen by flags) resumed to the
figures the code that wrote them gave."""
import json
import shutil
from pathlib import Path

import pytest
import torch

from ks_torchrl.pipeline.checkpoint import POLICY_FORMAT, TRAINING_FORMAT, load_checked
from omegaconf import OmegaConf

from ks_torchrl.pipeline.config import RecipeError, load_config, saved_config, stages_of, teacher_config
from ks_torchrl.pipeline.schema import STAGE_SECTIONS
from ks_torchrl.pipeline.stages import STAGES
from ks_torchrl.pipeline.train import train

OLD = Path(__file__).parent / "data" / "old_layout"
QUIET = lambda *a: None   # noqa: E731


def test_recipes_list_their_stages():
    assert list(load_config("E1_sensors").stages) == ["ddpg", "apg"] and list(load_config("E3_sensors").stages) == ["ddpg", "apg"]
    for target in ("E1", "E2", "E3"):   # the distilled recipes train their teacher first
        assert list(load_config(target).stages) == ["teacher", "distill", "apg"]
        assert load_config(target).distill.teacher == "stage" and load_config(target).teacher.recipe == f"{target}_state"
    assert load_config("E3").buffer.reflect == load_config("E3_sensors").buffer.reflect == 0.5   # the recipes E3 builds on
    assert list(load_config("E2_sensors").stages) == ["ddpg"] and list(load_config("E1_teacher").stages) == ["distill"]
    for target in ("E1", "E2", "E3"):   # the distilled recipe and its teacher's: the same plant and costs
        student, teacher = load_config(target), load_config(f"{target}_state")
        assert student.env == teacher.env and student.distill.state_head == 1.0
        made, recipe = (OmegaConf.to_container(c) for c in (teacher_config(load_config(target, ["seed=4"])),
                                                             load_config(f"{target}_state", ["seed=4"])))
        # the teacher stage trains the <T>_state recipe changed by the run's teacher.overrides (E1's, E3's shortened)
        shortened = list(load_config(target).teacher.overrides)
        assert made.pop("overrides") == shortened and recipe.pop("overrides") == ["seed=4"]
        changed = OmegaConf.to_container(load_config(f"{target}_state", ["seed=4", *shortened]))
        assert changed.pop("overrides") == ["seed=4", *shortened] and made == changed
        assert (made == recipe) == (not shortened) and (target in ("E1", "E3")) == bool(shortened)
    assert set(STAGES) == set(STAGE_SECTIONS)   # the runner has a class for every name the schema allows


@pytest.mark.parametrize("override, message", [
    ("loss.algorithm=apg", r"loss.algorithm=apg is now a stage: write stages=\[apg\]"),
    ("loss.algorithm=distill", r"write stages=\[distill\]"),
    ("apg.finetune=true", r"apg.finetune is now a stage: write stages=\[ddpg,apg\]"),
    ("shac.finetune=true", r"write stages=\[ddpg,shac\]"),
    ("shac.finetune=false", "shac.finetune is now a stage: remove it"),
    ("stages=[ddpg,ppo]", "'ppo' is not a stage; stages: teacher, ddpg, apg, shac, distill"),
    ("stages=[apg,ddpg]", "the ddpg stage trains from scratch, so it comes first"),
    ("stages=[ddpg,apg,apg]", "a stage is listed twice"),
    ("stages=[]", "at least one stage"),
])
def test_old_flags_and_bad_stage_lists_are_refused_in_one_line(override, message):
    with pytest.raises(RecipeError, match=message) as err:
        load_config("smoke", [override])
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("overrides, message", [
    (["stages=[distill,teacher,apg]"], r"the teacher stage comes first"),
    (["stages=[teacher,apg]"], r"hands its actor to the distill stage"),
    (["stages=[distill,apg]"], r"distill.teacher=stage is the teacher stage's actor, but stages=\['distill', 'apg'\]"),
    (["teacher.overrides=[collector.total_framez=3]"], r"teacher.recipe='E1_state': invalid key .*total_framez"),
    (["teacher.overrides=[network.actor_key=observation]"], r"network.actor_key='observation'; the distill stage's "
                                                            r"teacher needs 'state'"),
    (["teacher.recipe=E1"], r"teacher.recipe='E1' has a teacher stage of its own"),
    (["teacher.overrides=[env.target=E2]"], r"env.target='E2'; the distill stage's teacher needs 'E1'"),
    (["teacher.recipe=no_such"], r"unknown recipe 'no_such'"),
])
def test_a_teacher_stage_that_cannot_run_is_refused_before_training(overrides, message):
    with pytest.raises(RecipeError, match=message) as err:
        load_config("E1", overrides)
    assert "\n" not in str(err.value)


def test_the_teacher_takes_the_runs_seed_plant_and_evaluation_and_its_own_overrides():
    cfg = load_config("E1", ["seed=7", "env.horizon=100", "eval.n=64", "teacher.overrides=[apg.iterations=5]"])
    t = teacher_config(cfg)
    assert (t.seed, t.env, t.eval.n, t.apg.iterations, list(t.stages)) == (7, cfg.env, 64, 5, ["ddpg", "apg"])
    assert cfg.apg.iterations == 500   # the student's own apg stage keeps the recipe's
    smoke = teacher_config(load_config("smoke_distill"))   # teacher.recipe empty: the base read on the state
    assert (smoke.name, smoke.network.actor_key, list(smoke.stages)) == ("smoke", "state", ["ddpg"])


def test_a_recipe_file_with_the_old_flags_is_refused(tmp_path):
    recipe = tmp_path / "mine.yaml"
    recipe.write_text("base: E2\nname: mine\napg:\n  finetune: true\n")
    with pytest.raises(RecipeError, match=r"mine.yaml.*apg.finetune is now a stage"):
        load_config(str(recipe))


def test_stored_recipes_of_the_old_flags_read_as_their_stages():
    assert stages_of({"loss": {"algorithm": "td3"}, "apg": {"finetune": True}}) == ["ddpg", "apg"]
    assert stages_of({"loss": {"algorithm": "distill"}, "shac": {"finetune": True}}) == ["distill", "shac"]
    assert stages_of({"loss": {"algorithm": "shac"}}) == ["shac"]
    assert stages_of({"loss": {"algorithm": "shac"}, "apg": {"finetune": True}}) == ["shac"]   # E1's flag, not used
    cfg = saved_config({"name": "old", "loss": {"algorithm": "apg"}, "apg": {"tau": 0.5, "finetune": False}})
    assert list(cfg.stages) == ["apg"] and cfg.loss.algorithm == "ddpg"
    assert cfg.shac.tau == cfg.distill.mpc_tau == 0.5   # both read apg.tau then


def _old_folder(tmp_path, name):
    run = tmp_path / name
    shutil.copytree(OLD / name, run)
    return run


@pytest.mark.timeout(150)
@pytest.mark.parametrize("name", ["smoke", "distill"])
def test_a_run_folder_of_the_older_layout_resumes_to_the_figures_of_the_code_that_wrote_it(tmp_path, name):
    """``smoke``: DDPG finished (``latest.pt``), APG stopped at iteration 1 of 3 (``apg.pt``), written
    with ``apg.finetune=true``; ``distill``: stopped after round 1 of 2. The expected figures are those
    the code of that layout gave when it resumed the same folders."""
    expected = json.loads((OLD / "expected.json").read_text())[name]
    run = _old_folder(tmp_path, name)
    result = train("smoke", [f"resume={run}"], log=QUIET)
    close = lambda x: pytest.approx(x, rel=1e-5, abs=1e-7)   # noqa: E731  (float32 sums in another order)
    assert result["final_distance"] == close(expected["final_distance"])
    assert result["best_validated"]["final_distance"] == close(expected["best_validated"]["final_distance"])
    assert result["mean_action_norm"] == close(expected["mean_action_norm"])
    if name == "smoke":
        assert result["ddpg"]["policy"] == "policy_ddpg.pt" and result["apg_iterations"] == 3
        assert list(result["stages"]) == ["ddpg", "apg"] and (run / "checkpoints" / "apg.pt").is_file()


def test_an_unreadable_stage_checkpoint_is_refused_in_one_line(tmp_path):
    from ks_torchrl.pipeline.checkpoint import CheckpointError

    run = _old_folder(tmp_path, "smoke")
    (run / "checkpoints" / "apg.pt").write_bytes(b"truncated")
    with pytest.raises(CheckpointError, match="not a readable checkpoint") as err:
        train("smoke", [f"resume={run}"], log=QUIET)
    assert "\n" not in str(err.value)


@pytest.mark.timeout(150)
def test_ddpg_then_apg_writes_a_checkpoint_and_a_record_per_stage_and_resumes_between_them(tmp_path):
    args = [f"run_dir={tmp_path}", "logger.backend=none", "stages=[ddpg,apg]", "collector.total_frames=120",
            "apg.iterations=2", "apg.batch=2", "apg.horizon=0.5", "apg.validate_every=1", "eval.n=2"]
    whole = train("smoke", args, log=QUIET)
    run = tmp_path / "smoke"
    for name in ("ddpg.pt", "ddpg.json", "apg.pt"):
        assert (run / "checkpoints" / name).is_file(), name
    record = json.loads((run / "checkpoints" / "ddpg.json").read_text())
    assert record["stats"]["frames"] == 120 and record["evaluation"]["policy"] == "policy_ddpg.pt"
    assert whole["stages"]["ddpg"]["frames"] == 120 and whole["stages"]["apg"]["iterations"] == 2
    assert load_checked(run / "checkpoints" / "ddpg.pt", TRAINING_FORMAT)["stage"] == "ddpg"
    # stopped after the ddpg stage ended, before the apg stage's first checkpoint: it starts from the
    # ddpg stage's policy file and gives the same figures
    (run / "checkpoints" / "apg.pt").unlink()
    (run / "eval.json").unlink()
    again = train("smoke", [f"resume={run}"], log=QUIET)
    assert again["final_distance"] == pytest.approx(whole["final_distance"], rel=1e-5, abs=1e-7)
    assert again["ddpg"]["successes"] == whole["ddpg"]["successes"]
    tuned = load_checked(run / "policy.pt", POLICY_FORMAT)["actor"]
    ddpg = load_checked(run / "policy_ddpg.pt", POLICY_FORMAT)["actor"]
    assert not all(torch.equal(ddpg[k], tuned[k]) for k in ddpg)
