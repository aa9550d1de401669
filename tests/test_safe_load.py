"""No file loads code: policy files, checkpoints and labels are read with ``weights_only=True``; a
crafted file is refused in one line and its payload never runs; files of the older format are
refused with the command that converts them, and convert."""
import os
import pickle

import pytest
import torch

from ks_torchrl.pipeline.checkpoint import (TRAINING_FORMAT, VERSION, CheckpointError, convert_checkpoint,
                                            load_checked, plain_buffer_state, tree_buffer_state)

class Payload:
    """Unpickling this runs ``touch <marker>`` (what a crafted ``.pt`` does)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def _crafted(path, marker, fmt=TRAINING_FORMAT):
    torch.save({"format": fmt, "version": VERSION, "config": {}, "actor": Payload(marker), "critic": {},
                "loss": {}, "buffer": {}, "frames": 0}, path)
    return path


def test_the_payload_runs_under_a_plain_unpickler(tmp_path):
    # the crafted file is live: a loader that trusts it creates the marker
    marker = tmp_path / "ran"
    torch.load(_crafted(tmp_path / "x.pt", marker), weights_only=False)
    assert marker.exists()


def _command(args, capsys):
    from ks_torchrl.cli import main

    code = main(args)
    return code, capsys.readouterr().err.strip().splitlines()


def test_a_crafted_policy_file_given_to_evaluate_is_refused_in_one_line(tmp_path, capsys):
    marker = tmp_path / "ran"
    path = _crafted(tmp_path / "policy.pt", marker, fmt="ks_torchrl-policy")
    code, lines = _command(["evaluate", f"checkpoint={path}", "n=1"], capsys)
    assert code == 2 and len(lines) == 1, lines
    assert "asks to run code when loaded" in lines[0] and "posix.system" in lines[0] and str(path) in lines[0]
    assert not marker.exists()


def test_a_crafted_checkpoint_given_to_resume_is_refused_in_one_line(tmp_path, capsys):
    marker = tmp_path / "ran"
    run = tmp_path / "smoke"
    (run / "checkpoints").mkdir(parents=True)
    _crafted(run / "checkpoints" / "latest.pt", marker)
    code, lines = _command(["train", f"resume={run}"], capsys)
    assert code == 2 and len(lines) == 1, lines
    assert "asks to run code when loaded" in lines[0]
    assert not marker.exists()


def test_a_crafted_legacy_pickle_is_refused_too(tmp_path):
    marker = tmp_path / "ran"
    path = tmp_path / "legacy.pt"
    with open(path, "wb") as fh:   # not torch's zip format: a bare pickle stream
        pickle.dump({"format": TRAINING_FORMAT, "actor": Payload(marker)}, fh)
    with pytest.raises(CheckpointError, match="refused|not a readable checkpoint"):
        load_checked(path, TRAINING_FORMAT)
    assert not marker.exists()


def test_crafted_labels_are_refused(tmp_path):
    from ks_torchrl.pipeline.config import RecipeError
    from ks_torchrl.pipeline.labels import load_labels

    marker = tmp_path / "ran"
    path = tmp_path / "labels.pt"
    torch.save({"format": "x", "observation": Payload(marker)}, path)
    with pytest.raises(RecipeError, match="cannot be read"):
        load_labels(str(path), 8, 4)
    assert not marker.exists()


def _prioritized_buffer(n=50, capacity=64):
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer

    buf = TensorDictPrioritizedReplayBuffer(alpha=0.6, beta=0.4, storage=LazyTensorStorage(capacity), batch_size=8,
                                            priority_key="td_error")
    data = TensorDict({"x": torch.arange(n, dtype=torch.float32)[:, None], "td_error": torch.rand(n) * 3}, [n])
    buf.extend(data)
    buf.update_priority(torch.arange(n), data["td_error"])
    return buf


def test_the_prioritized_sampler_round_trips_as_plain_data(tmp_path):
    buf = _prioritized_buffer()
    path = tmp_path / "b.pt"
    torch.save(plain_buffer_state(buf.state_dict()), path)
    state = torch.load(path, weights_only=True)   # plain: no allowlist needed
    other = _prioritized_buffer(n=10)
    other.load_state_dict(tree_buffer_state(state))
    for key in ("_sum_tree", "_min_tree"):
        a, b = buf._sampler.__dict__[key], other._sampler.__dict__[key]
        assert type(a) is type(b) and a.size == b.size
        assert torch.equal(torch.as_tensor(a[torch.arange(64)]), torch.as_tensor(b[torch.arange(64)]))
    assert buf._sampler._sum_tree.query(0, 50) == pytest.approx(other._sampler._sum_tree.query(0, 50))
    assert float(other._sampler._min_tree.query(50, 64)) > 1e30   # rows never written keep the identity
    assert other._sampler._max_priority == buf._sampler._max_priority


def test_an_old_training_checkpoint_is_refused_with_the_command_and_converts(tmp_path, capsys):
    buf = _prioritized_buffer()
    path = tmp_path / "latest.pt"
    torch.save({"format": TRAINING_FORMAT, "version": VERSION, "config": {}, "buffer": buf.state_dict(),
                "frames": 50}, path)   # as written before: the segment trees pickled as objects
    with pytest.raises(CheckpointError, match=f"convert it once with: ks-torchrl convert {path}"):
        load_checked(path, TRAINING_FORMAT)
    code, lines = _command(["convert", str(path)], capsys)
    assert code == 0, lines
    assert (tmp_path / "latest.pt.before-convert").is_file()
    ckpt = load_checked(path, TRAINING_FORMAT)
    other = _prioritized_buffer(n=10)
    other.load_state_dict(tree_buffer_state(ckpt["buffer"]))
    assert torch.equal(torch.as_tensor(other._sampler._sum_tree[torch.arange(64)]),
                       torch.as_tensor(buf._sampler._sum_tree[torch.arange(64)]))
    assert convert_checkpoint(path)["converted"] is False   # a second conversion changes nothing


def test_convert_refuses_a_crafted_file_without_running_it(tmp_path):
    marker = tmp_path / "ran"
    path = _crafted(tmp_path / "latest.pt", marker)
    with pytest.raises(CheckpointError, match="asks to run code"):
        convert_checkpoint(path)
    assert not marker.exists()


def test_every_shipped_file_loads_without_an_allowlist():
    from pathlib import Path

    import ks_torchrl

    files = sorted((Path(ks_torchrl.__file__).parent / "data").rglob("*.pt"))
    assert len(files) >= 10
    for path in files:
        torch.load(path, map_location="cpu", weights_only=True)
