"""The smoke recipe end to end, checkpoints, bad checkpoints (SIGKILL and resume: tests/test_faults.py)."""
import json

import pytest
import torch
from tensordict import TensorDict

from ks_torchrl.pipeline.checkpoint import CheckpointError, load_checked, TRAINING_FORMAT
from ks_torchrl.cli import main
from ks_torchrl.pipeline.stages.ddpg import check_finite
from ks_torchrl.pipeline.train import train


def test_smoke_recipe_end_to_end(tmp_path):
    result = train("smoke", [f"run_dir={tmp_path}", "logger.backend=csv", "eval.every_frames=200"],
                   log=lambda *a: None)
    run = tmp_path / "smoke"
    assert result["frames"] == 400 and result["updates"] > 0 and result["n"] == 3
    assert result["best_validated"]["n"] == 3  # validation ran and kept its best policy
    for name in ("config.yaml", "policy.pt", "policy_best.pt", "eval.json", "checkpoints/ddpg.pt"):
        assert (run / name).is_file(), name
    scalars = run / "smoke" / "scalars"
    assert (scalars / "loss_critic.csv").read_text().strip() and (scalars / "distance.csv").read_text().strip()
    ckpt = load_checked(run / "checkpoints/ddpg.pt", TRAINING_FORMAT)
    assert ckpt["frames"] == 400 and ckpt["buffer"]["_storage"]["_len"] == 400
    assert set(json.loads((run / "eval.json").read_text())) >= {
        "target", "n", "successes", "success_rate", "time_to_target", "final_distance", "mean_action_norm"}


def _leaves(tree):
    if isinstance(tree, dict):
        for v in tree.values():
            yield from _leaves(v)
    elif isinstance(tree, torch.Tensor):
        yield tree


def test_checkpoint_holds_only_the_filled_rows(tmp_path):
    # buffer.size is far above what the run collects: the buffer is sized to the run, and the
    # checkpoint stores the rows written so far, not the capacity
    train("smoke", [f"run_dir={tmp_path}", "logger.backend=none", "buffer.size=1000000",
                    "collector.total_frames=400", "checkpoint_every=200"], log=lambda *a: None)
    path = tmp_path / "smoke" / "checkpoints" / "ddpg.pt"
    ckpt = load_checked(path, TRAINING_FORMAT)
    rows = list(_leaves(ckpt["buffer"]["_storage"]["_storage"]))
    assert rows and all(t.shape[0] == 400 for t in rows)
    row_bytes = sum(t.nelement() * t.element_size() for t in rows)
    assert path.stat().st_size < row_bytes + 2_000_000   # rows, networks, optimizer, sum trees


def test_evaluate_cli_on_policy(tmp_path, capsys):
    train("smoke", [f"run_dir={tmp_path}", "logger.backend=none"], log=lambda *a: None)
    assert main(["evaluate", f"checkpoint={tmp_path / 'smoke' / 'policy.pt'}", "n=2", "t_end=2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n"] == 2 and len(out["final_distance"]) == 2 and out["target"] == "E2"


def test_nan_never_enters_the_buffer():
    batch = TensorDict({"observation": torch.zeros(4, 4), "next": {"reward": torch.tensor([[0.0], [float("nan")], [0.0], [0.0]])}}, [4])
    with pytest.raises(FloatingPointError, match="next.*reward|reward"):
        check_finite(batch)


def test_corrupt_and_wrong_checkpoints_give_clear_errors(tmp_path, capsys):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "latest.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        train("smoke", [f"resume={run}"])
    assert main(["train", f"resume={run}"]) == 2
    assert "not a readable checkpoint" in capsys.readouterr().err
    torch.save({"format": "ks_torchrl-training-checkpoint", "version": 99}, run / "checkpoints" / "latest.pt")
    with pytest.raises(CheckpointError, match="version 99"):
        train("smoke", [f"resume={run}"])
    with pytest.raises(CheckpointError, match="no checkpoint"):
        train("smoke", [f"resume={tmp_path / 'missing'}"])


def test_wrong_recipe_key_fails_before_training(tmp_path, capsys):
    assert main(["train", "recipe=smoke", f"run_dir={tmp_path}", "optim.lr=1"]) == 2
    assert "optim.lr" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing was created


def test_wandb_logger_runs_offline(tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    train("smoke", [f"run_dir={tmp_path}", "logger.backend=wandb", "collector.total_frames=120"],
          log=lambda *a: None)
    runs = list((tmp_path / "smoke" / "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and any(runs[0].rglob("*.wandb"))


def test_cuda_device_is_checked_before_training():
    import torch

    from ks_torchrl.pipeline.config import RecipeError, load_config

    with pytest.raises(RecipeError, match="env.device='tpu' is not valid"):
        load_config("smoke", ["env.device=tpu"])
    if not torch.cuda.is_available():
        with pytest.raises(RecipeError, match="CUDA is not available"):
            load_config("smoke", ["env.device=cuda"])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_smoke_training_on_cuda(tmp_path):
    from ks_torchrl.pipeline.train import train

    result = train("smoke", ["env.device=cuda", f"run_dir={tmp_path}"], log=lambda *a: None)
    assert result["frames"] >= 400 and result["n"] == 3


def test_cudagraphs_update_path_matches_the_plain_update(tmp_path):
    # Without CUDA, CudaGraphModule passes through: the graphed update must then do exactly what
    # the plain one does from the same state and sample (same parameters after the step, same TD
    # errors handed back for the priorities).
    import warnings

    from ks_torchrl.pipeline.config import load_config
    from ks_torchrl.pipeline.stages import DDPGStage

    trainers = []
    for graphs in (False, True):
        cfg = load_config("smoke", [f"cudagraphs={str(graphs).lower()}", "logger.backend=none",
                                    "collector.total_frames=160", "eval.every_frames=0"])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            trainers.append(DDPGStage(cfg, tmp_path / f"run{graphs}", log=lambda *a: None))
    plain, graphed = trainers
    plain.train()
    import io

    saved = io.BytesIO()   # through bytes, as a checkpoint file: no tensor shared between the two
    torch.save(plain.state_dict(), saved)
    saved.seek(0)
    graphed.load_state_dict(torch.load(saved, weights_only=False))
    sample = plain.buffer.sample()
    other = sample.clone().exclude("td_error")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        losses = [t.update_fn(s, True) for t, s in ((plain, sample), (graphed, other))]
    torch.testing.assert_close(losses[0], losses[1])
    torch.testing.assert_close(other["td_error"], sample["td_error"])
    assert float(sample["td_error"].abs().max()) > 0
    for a, b in zip(plain.actor.parameters(), graphed.actor.parameters()):
        torch.testing.assert_close(a, b)
