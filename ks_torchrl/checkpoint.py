"""Atomic checkpoint files and their validation."""
from __future__ import annotations

import os
import subprocess
import tempfile
from pathlib import Path

import torch

TRAINING_FORMAT = "ks_torchrl-training-checkpoint"
POLICY_FORMAT = "ks_torchrl-policy"
VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, unreadable, of another format or version, or incomplete."""


def save_atomic(obj: dict, path: Path) -> None:
    """``torch.save`` to a temporary file in the same folder, then rename: the old file stays
    complete until the new one is."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(obj, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; checkpoints are ordinary files
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def save_policy_file(path, cfg, actor, critic, commit: str, frames: int, updates: int) -> Path:
    """A policy file (``POLICY_FORMAT``): the recipe, counters, actor and critic weights."""
    from omegaconf import OmegaConf

    path = Path(path)
    save_atomic({"format": POLICY_FORMAT, "version": VERSION, "commit": commit,
                 "config": OmegaConf.to_container(cfg), "frames": frames, "updates": updates,
                 "actor": actor.state_dict(), "critic": critic.state_dict()}, path)
    return path


def load_checked(path, expected_format: str, required=()) -> dict:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # a truncated or foreign file: say so, not a pickle traceback
        raise CheckpointError(f"{path} is not a readable checkpoint ({type(err).__name__}: {err})") from None
    if not isinstance(obj, dict) or obj.get("format") not in (TRAINING_FORMAT, POLICY_FORMAT):
        raise CheckpointError(f"{path} is not a ks_torchrl checkpoint")
    if expected_format == TRAINING_FORMAT and obj["format"] != TRAINING_FORMAT:
        raise CheckpointError(f"{path} is a policy file, not a training checkpoint: it cannot resume training")
    if obj.get("version") != VERSION:
        raise CheckpointError(f"{path} has checkpoint version {obj.get('version')!r}; this code reads {VERSION}")
    missing = [k for k in required if k not in obj]
    if missing:
        raise CheckpointError(f"{path} lacks {missing}")
    return obj


def git_commit() -> str:
    try:
        root = Path(__file__).resolve().parent.parent
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True,
                              text=True, timeout=5).stdout.strip() or "unknown"
    except Exception:
        return "unknown"
