"""Checkpoint files: what they hold, their atomic writing and their validation.

Two formats: a *training checkpoint* (``checkpoints/latest.pt``: everything a run needs to resume,
built by :func:`training_state` and read back by :func:`restore_training_state`) and a *policy
file* (``policy*.pt``: the recipe, the counters and the actor and critic weights,
:func:`save_policy_file`).
"""
from __future__ import annotations

import copy
import os
import resource
import subprocess
import tempfile
from pathlib import Path

import torch
from omegaconf import OmegaConf

TRAINING_FORMAT = "ks_torchrl-training-checkpoint"
POLICY_FORMAT = "ks_torchrl-policy"
VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, unreadable, of another format or version, or incomplete."""


def _write_failure(err: Exception, folder: Path) -> str:
    """Why a write failed, in words: torch.save reports it as a RuntimeError of its C++ writer."""
    if isinstance(err, OSError) and err.strerror:
        return err.strerror
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if limit != resource.RLIM_INFINITY:
        return f"file too large: this process may write at most {limit} bytes a file (RLIMIT_FSIZE)"
    try:
        if os.statvfs(folder).f_bavail == 0:
            return "no space left on the device"
    except OSError:
        pass
    return str(err).splitlines()[0]


class CheckpointWriteError(CheckpointError):
    """A file that could not be written (a full disk, a file-size limit, no permission); the
    previous file of that name is intact."""


def save_atomic(obj: dict, path: Path) -> None:
    """``torch.save`` to a temporary file in the same folder, fsync, then rename: the old file
    stays complete until the new one is. A failed write (a full disk, a file-size limit) leaves
    no partial file behind and raises :class:`CheckpointWriteError` in one line."""
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        with os.fdopen(fd, "wb") as fh:
            torch.save(obj, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; checkpoints are ordinary files
        os.replace(tmp, path)
    except (OSError, RuntimeError) as err:
        reason = _write_failure(err, path.parent)
        kept = "the previous one is intact" if path.exists() else "there was none before"
        raise CheckpointWriteError(f"could not write {path} ({reason}); {kept}") from None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


def save_policy_file(path, cfg, actor, critic, commit: str, frames: int, updates: int) -> Path:
    """A policy file (``POLICY_FORMAT``): the recipe, counters, actor and critic weights."""
    path = Path(path)
    save_atomic({"format": POLICY_FORMAT, "version": VERSION, "commit": commit,
                 "config": OmegaConf.to_container(cfg), "frames": frames, "updates": updates,
                 "actor": actor.state_dict(), "critic": critic.state_dict()}, path)
    return path


# -- the replay buffer's rows ------------------------------------------------------------------
def _map_rows(tree, fn):
    if isinstance(tree, dict):   # a shallow copy keeps the mapping's type and attributes (batch size)
        out = copy.copy(tree)
        for k, v in tree.items():
            out[k] = _map_rows(v, fn)
        return out
    return fn(tree) if isinstance(tree, torch.Tensor) else tree


def _map_storage(buffer_state: dict, fn) -> dict:
    """``buffer_state`` with ``fn`` applied to every tensor of its storage (the rest shared)."""
    storage = buffer_state["_storage"]
    if not isinstance(storage.get("_storage"), dict) or not storage["_storage"]:
        return buffer_state
    mapped = copy.copy(storage)
    mapped["_storage"] = _map_rows(storage["_storage"], fn)
    out = copy.copy(buffer_state)
    out["_storage"] = mapped
    return out


def filled_rows(buffer_state: dict) -> dict:
    """A replay buffer's state dict with its storage cut to the rows written so far.

    The storage is preallocated to its capacity on the first write; a checkpoint needs only the
    filled rows (``len(buffer)`` of them; the ring has not wrapped while the capacity is at most
    the run's frames). :func:`padded_rows` restores the capacity on load.
    """
    n = int(buffer_state["_storage"]["_len"])
    return _map_storage(buffer_state, lambda t: t[:n].clone())


def padded_rows(buffer_state: dict, capacity: int) -> dict:
    """Inverse of :func:`filled_rows`: zero rows appended up to ``capacity``."""
    def pad(t):
        if t.shape[0] >= capacity:
            return t
        return torch.cat([t, t.new_zeros((capacity - t.shape[0], *t.shape[1:]))])

    return _map_storage(buffer_state, pad)


# -- a training checkpoint's content -------------------------------------------------------------
def training_state(cfg, counters: dict, parts: dict, buffer, generators: dict, best_score, commit: str) -> dict:
    """The content of ``checkpoints/latest.pt``.

    ``counters``: frames, updates, batches; ``parts``: name -> module or optimizer (their
    ``state_dict``); ``buffer``: the replay buffer (its filled rows only); ``generators``: name ->
    ``torch.Generator`` (or ``None``); the global torch generator is always saved.
    """
    return {"format": TRAINING_FORMAT, "version": VERSION, "commit": commit, "config": OmegaConf.to_container(cfg),
            **counters, **{name: part.state_dict() for name, part in parts.items()},
            "buffer": filled_rows(buffer.state_dict()), "torch_rng": torch.get_rng_state(),
            **{f"{name}_rng": (g.get_state() if g is not None else None) for name, g in generators.items()},
            "best_score": best_score}


def restore_training_state(ckpt: dict, parts: dict, buffer, capacity: int, generators: dict) -> dict:
    """Loads :func:`training_state`'s ``ckpt`` into ``parts``, ``buffer`` and ``generators``;
    returns the counters and the best validation score. A checkpoint of other parts is a
    :class:`CheckpointError` naming what does not fit."""
    try:
        for name, part in parts.items():
            part.load_state_dict(ckpt[name])
        buffer.load_state_dict(padded_rows(ckpt["buffer"], capacity))
    except (RuntimeError, KeyError, ValueError) as err:
        raise CheckpointError(f"checkpoint does not fit this recipe's parts: {err}") from None
    for name, g in generators.items():
        if g is not None and ckpt.get(f"{name}_rng") is not None:
            g.set_state(ckpt[f"{name}_rng"])
    torch.set_rng_state(ckpt["torch_rng"])
    return {"frames": ckpt["frames"], "updates": ckpt["updates"], "batches": ckpt["batches"],
            "validations": ckpt.get("validations", 0), "best_score": ckpt.get("best_score")}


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
        root = Path(__file__).resolve().parents[2]
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True,
                              text=True, timeout=5).stdout.strip() or "unknown"
    except Exception:
        return "unknown"
