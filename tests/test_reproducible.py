"""The same recipe and seed twice on one machine give the same run: bit-identical policies and equal
evaluation figures, for the ddpg stage (prioritized replay, parameter and OU noise, the in-process
collector and collector workers), the teacher, distill and apg stages; and a run stopped and resumed
equals the uninterrupted run.

Each pair of runs is made in one process, one after the other: a generator that the run does not
seed (numpy's global one, which TorchRL's prioritized sampler drew from before the buffer had a
generator of its own; a worker's torch generator) goes on between the two and makes them differ."""
import glob
import json
from pathlib import Path

import pytest
import torch

from ks_torchrl.analysis.report import collect
from ks_torchrl.pipeline import train as runner
from ks_torchrl.pipeline.checkpoint import POLICY_FORMAT, load_checked
from ks_torchrl.pipeline.faults import Interrupted
from ks_torchrl.pipeline.train import train

pytestmark = pytest.mark.timeout(240)
QUIET = lambda *a: None   # noqa: E731
FIGURES = ("successes", "final_distance", "final_distance_mean", "time_to_target", "mean_action_norm")


def _weights(path) -> dict:
    ckpt = load_checked(path, POLICY_FORMAT, required=("actor", "critic"))
    return {**{f"actor.{k}": v for k, v in ckpt["actor"].items()}, **{f"critic.{k}": v for k, v in ckpt["critic"].items()}}


def assert_same_run(a: dict, b: dict, folders=(), policies=("policy.pt",)) -> None:
    """Two runs' ``eval.json`` figures equal, and their policy files' weights bit for bit."""
    assert {k: a[k] for k in FIGURES} == {k: b[k] for k in FIGURES}
    for policy in policies:
        wa, wb = (_weights(f"{folder}/{policy}") for folder in folders)
        assert wa.keys() == wb.keys()
        different = [k for k in wa if not torch.equal(wa[k], wb[k])]
        assert not different, f"{policy}: {different[:3]} differ (largest {max((wa[k] - wb[k]).abs().max() for k in different):.3g})"


def _run(tmp_path, name: str, recipe: str, *overrides, log=QUIET) -> tuple[dict, str]:
    result = train(recipe, [f"run_dir={tmp_path / name}", "seed=3", *overrides], log=log)
    return result, result["run_dir"]


SMOKE = ("logger.backend=none",)   # 400 frames: 10 batches of 10 steps a plant, episodes of 20 steps


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """``smoke`` with seed 3, the run the others of the same recipe are compared with."""
    return _run(tmp_path_factory.mktemp("smoke"), "whole", "smoke", *SMOKE)


@pytest.fixture(scope="module")
def distilled(tmp_path_factory):
    """``smoke_distill`` from nothing with seed 3 (teacher, distill, apg)."""
    return _run(tmp_path_factory.mktemp("distilled"), "whole", "smoke_distill", *SMOKE)


def test_the_ddpg_stage_twice_gives_the_same_policy(tmp_path, smoke_run):
    a, run_a = smoke_run
    b, run_b = _run(tmp_path, "b", "smoke", *SMOKE)
    assert a["updates"] == b["updates"] > 0
    assert_same_run(a, b, (run_a, run_b))


def test_the_ddpg_stage_with_collector_workers_twice_gives_the_same_policy(tmp_path):
    workers = ("collector.num_workers=2", "collector.backend=process", "collector.start_method=fork",
               "exploration.param_noise=false")   # the OU noise of each worker's copy of the policy
    a, run_a = _run(tmp_path, "a", "smoke", *SMOKE, *workers)
    b, run_b = _run(tmp_path, "b", "smoke", *SMOKE, *workers)
    assert_same_run(a, b, (run_a, run_b))


def test_a_distillation_from_nothing_twice_gives_the_same_teacher_and_student(tmp_path, distilled):
    a, run_a = distilled
    b, run_b = _run(tmp_path, "b", "smoke_distill", *SMOKE)
    assert list(a["stages"]) == ["teacher", "distill", "apg"]
    assert_same_run(a, b, (run_a, run_b), ("teacher/policy.pt", "policy_distill.pt", "policy.pt"))
    assert_same_run(a["teacher"], b["teacher"], policies=())   # the teacher's figures in eval.json
    # report: one row per run (not one more per teacher folder), the teacher's figures and the times beside it
    rows = collect([run_a, tmp_path])
    assert sorted(r["run"] for r in rows) == sorted([run_a, run_b])
    teacher = json.loads((Path(run_a) / "teacher" / "eval.json").read_text())
    row = next(r for r in rows if r["run"] == run_a)
    assert (row["teacher_within"], row["teacher_held"]) == (teacher["successes"], teacher["reached"])
    assert row["wall_parts"].startswith("teacher ") and "(ddpg " in row["wall_parts"] and "regression " in row["wall_parts"]


class _StopAt:
    """A stop request (as SIGTERM sets it) raised when the run logs a line holding ``needle``."""

    def __init__(self, needle: str):
        self.needle, self.requested, self.signum, self.name = needle, False, 15, "SIGTERM"

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def log(self, line, *rest) -> None:
        if self.needle in str(line):
            self.requested = True


@pytest.mark.parametrize("recipe, needle, stage", [
    # mid-episode (5 batches of 10 steps, episodes of 20): the collector's carried state is restored
    ("smoke", "checkpoint at 200 frames", "ddpg"),
    # inside the teacher's own ddpg stage, then between the student's distillation rounds
    ("smoke_distill", "checkpoint at 200 frames", "teacher"),
    ("smoke_distill", "distill round round 0", "distill"),
])
def test_a_run_stopped_and_resumed_equals_the_uninterrupted_run(tmp_path, monkeypatch, request, recipe, needle, stage):
    whole, run_whole = request.getfixturevalue("smoke_run" if recipe == "smoke" else "distilled")
    stop = _StopAt(needle)
    monkeypatch.setattr(runner, "StopRequest", lambda: stop)
    with pytest.raises(Interrupted, match="resume with") as stopped:
        _run(tmp_path, "cut", recipe, *SMOKE, log=stop.log)
    run_cut = glob.glob(str(tmp_path / "cut" / "*"))[0]
    assert str(stopped.value).endswith(f"resume with: ks-torchrl train resume={run_cut}")   # the run's, not its teacher's
    assert runner.read_checkpoints(runner.RunFolder(run_cut, None))[1].keys() == {stage}
    stop.requested, stop.needle = False, "no such line"
    resumed = train(recipe, [f"resume={run_cut}"], log=QUIET)
    policies = ("teacher/policy.pt", "policy.pt") if recipe == "smoke_distill" else ("policy.pt",)
    assert_same_run(whole, resumed, (run_whole, run_cut), policies)


def test_a_run_in_a_box_twice_gives_the_same_policy(tmp_path):
    """Kolmogorov flow (32 x 32, a 4 x 4 lattice): the ddpg stage on the agents' keys, then APG through
    the 2D plant (autograd through the FFT steps), twice with seed 3."""
    box = ("logger.backend=none", "stages=[ddpg,apg]", "apg.iterations=2", "apg.batch=4", "apg.horizon=1.0")
    a, run_a = _run(tmp_path, "a", "smoke_kolmogorov", *box)
    b, run_b = _run(tmp_path, "b", "smoke_kolmogorov", *box)
    assert a["updates"] == b["updates"] > 0
    assert_same_run(a, b, (run_a, run_b))
