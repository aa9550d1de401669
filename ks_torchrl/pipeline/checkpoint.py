"""Checkpoint files: what they hold, their atomic writing and their validation.

Two formats: a *training checkpoint* (``checkpoints/<stage>.pt``: everything a run needs to resume,
built by :func:`training_state` and read back by :func:`restore_training_state`) and a *policy
file* (``policy*.pt``: the recipe, the counters and the actor and critic weights,
:func:`save_policy_file`).

**No file loads code.** Every file is read by :func:`load_checked` with ``torch.load(...,
weights_only=True)`` and nothing added to its allowlist: tensors, plain containers, numbers and
strings, as torch's serialization notes advise for files from elsewhere (torch made it the default
in 2.6). A file that asks for anything else is refused in one line before any of it is built, and
the globals it asked for are named (``torch.serialization.get_unsafe_globals_in_checkpoint`` reads
them without running them). What is not plain in a run's state is written as plain data: the
prioritized sampler's segment trees (TorchRL pickles its C++ objects) as their leaf values
(:func:`plain_buffer_state`). A training checkpoint written before that holds those objects; it is
refused with the command that converts it (:func:`convert_checkpoint`, ``ks-torchrl convert``),
which reads it with only the segment trees and numpy's array types allowed, still without running
code.
"""
from __future__ import annotations

import copy
import os
import pickle
import resource
import shutil
import subprocess
import tempfile
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as package_version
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


# -- the prioritized sampler's segment trees, as plain data ----------------------------------------
SEGMENT_TREES = ("SumSegmentTreeFp32", "SumSegmentTreeFp64", "MinSegmentTreeFp32", "MinSegmentTreeFp64")
_TREE_KEY = "__segment_tree__"


def _tree_class(name: str):
    import torchrl._torchrl as ext

    if name not in SEGMENT_TREES:
        raise CheckpointError(f"unknown segment tree {name!r}; known: {', '.join(SEGMENT_TREES)}")
    return getattr(ext, name)


def _sampler_trees(buffer_state: dict, fn) -> dict:
    sampler = buffer_state.get("_sampler")
    if not isinstance(sampler, dict) or not any(k in sampler for k in ("_sum_tree", "_min_tree")):
        return buffer_state
    out, sampler = copy.copy(buffer_state), copy.copy(sampler)
    for key in ("_sum_tree", "_min_tree"):
        if key in sampler:
            sampler[key] = fn(sampler[key])
    out["_sampler"] = sampler
    return out


def plain_buffer_state(buffer_state: dict) -> dict:
    """A replay buffer's state dict with the prioritized sampler's segment trees (TorchRL's C++
    objects, which a ``weights_only`` load refuses) as plain data: the tree's name, its size and the
    leaves of the filled rows. :func:`tree_buffer_state` builds the trees back."""
    n = int(buffer_state["_storage"]["_len"])

    def plain(tree):
        if isinstance(tree, dict):
            return tree
        return {_TREE_KEY: type(tree).__name__, "size": int(tree.size),
                "values": torch.as_tensor(tree[torch.arange(n)]).clone() if n else torch.zeros(0)}

    return _sampler_trees(buffer_state, plain)


def tree_buffer_state(buffer_state: dict) -> dict:
    """Inverse of :func:`plain_buffer_state` (leaves past the filled rows keep the tree's identity)."""
    def tree(data):
        if not isinstance(data, dict):
            return data
        obj = _tree_class(data[_TREE_KEY])(int(data["size"]))
        if data["values"].numel():
            obj[torch.arange(data["values"].numel())] = data["values"]
        return obj

    return _sampler_trees(buffer_state, tree)


# -- a training checkpoint's content -------------------------------------------------------------
def training_state(cfg, counters: dict, parts: dict, buffer, generators: dict, best_score, commit: str) -> dict:
    """The content of the ddpg stage's ``checkpoints/ddpg.pt``.

    ``counters``: frames, updates, batches; ``parts``: name -> module or optimizer (their
    ``state_dict``); ``buffer``: the replay buffer (its filled rows only); ``generators``: name ->
    ``torch.Generator`` (or ``None``); the global torch generator is always saved.
    """
    return {"format": TRAINING_FORMAT, "version": VERSION, "commit": commit, "config": OmegaConf.to_container(cfg),
            **counters, **{name: part.state_dict() for name, part in parts.items()},
            "buffer": plain_buffer_state(filled_rows(buffer.state_dict())), "torch_rng": torch.get_rng_state(),
            **{f"{name}_rng": (g.get_state() if g is not None else None) for name, g in generators.items()},
            "best_score": best_score}


def restore_training_state(ckpt: dict, parts: dict, buffer, capacity: int, generators: dict) -> dict:
    """Loads :func:`training_state`'s ``ckpt`` into ``parts``, ``buffer`` and ``generators``;
    returns the counters and the best validation score. A checkpoint of other parts is a
    :class:`CheckpointError` naming what does not fit."""
    try:
        for name, part in parts.items():
            part.load_state_dict(ckpt[name])
        buffer.load_state_dict(tree_buffer_state(padded_rows(ckpt["buffer"], capacity)))
    except (RuntimeError, KeyError, ValueError) as err:
        raise CheckpointError(f"checkpoint does not fit this recipe's parts: {err}") from None
    for name, g in generators.items():
        if g is not None and ckpt.get(f"{name}_rng") is not None:
            g.set_state(ckpt[f"{name}_rng"])
    torch.set_rng_state(ckpt["torch_rng"])
    return {"frames": ckpt["frames"], "updates": ckpt["updates"], "batches": ckpt["batches"],
            "validations": ckpt.get("validations", 0), "best_score": ckpt.get("best_score")}


def _unsafe_globals(path: Path) -> list:
    try:
        return torch.serialization.get_unsafe_globals_in_checkpoint(path)
    except Exception:   # not a zip archive (a legacy pickle, a truncated file): nothing more to name
        return []


def _old_format_globals() -> list:
    """What a training checkpoint written before the plain segment trees asks for: TorchRL's
    segment trees, which pickle their leaves as a numpy array."""
    import numpy as np

    return [_tree_class(name) for name in SEGMENT_TREES] + [
        np._core.multiarray._reconstruct, np.ndarray, np.dtype, type(np.dtype(np.float32)), type(np.dtype(np.float64))]


def _is_old_format(names: list) -> bool:
    allowed = {f"{g.__module__}.{g.__qualname__}" for g in _old_format_globals()} | {
        "numpy.core.multiarray._reconstruct", "numpy._core.multiarray._reconstruct", "numpy.dtype"}
    return bool(names) and all(n in allowed or n.startswith("numpy.dtypes.") for n in names)


def _read(path: Path, extra_globals=()) -> dict:
    """``torch.load(path, weights_only=True)`` with ``extra_globals`` allowed; every failure is a
    :class:`CheckpointError` in one line, and a refused global is named."""
    try:
        with torch.serialization.safe_globals(list(extra_globals)):
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        names = _unsafe_globals(path)
        if not names and "Unsupported global" not in str(err):
            text = str(err).split("WeightsUnpickler error:", 1)[-1].strip()
            why = text.splitlines()[0].strip() if "WeightsUnpickler error:" in str(err) and text else "UnpicklingError"
            raise CheckpointError(f"{path} is not a readable checkpoint ({why})") from None
        if _is_old_format(names):
            raise CheckpointError(f"{path} was written before ks_torchrl stored only plain types (it holds TorchRL's "
                                  f"segment trees); convert it once with: ks-torchrl convert {path}") from None
        what = f" ({', '.join(names[:4])}{', ...' if len(names) > 4 else ''})" if names else ""
        raise CheckpointError(f"{path} asks to run code when loaded{what}: refused, nothing of it was loaded; "
                              "a ks_torchrl file holds only tensors and plain types") from None
    except Exception as err:  # a truncated or foreign file: say so, not a traceback
        first = (str(err).strip().splitlines() or [""])[0]
        raise CheckpointError(f"{path} is not a readable checkpoint ({type(err).__name__}: {first})") from None


def load_checked(path, expected_format: str, required=()) -> dict:
    """A policy file or training checkpoint, read without running code (see the module's
    docstring) and checked: its format, version and the keys in ``required``."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    obj = _read(path)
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


def convert_checkpoint(path) -> dict:
    """Rewrite a training checkpoint written before the plain segment trees as plain types, in
    place (atomically); the original is kept beside it as ``<name>.before-convert``.

    It is read with ``weights_only=True`` and only TorchRL's segment trees and numpy's array types
    allowed, so no code runs here either; anything else is refused as by :func:`load_checked`.
    A file that is plain already is left as it is. Returns ``{"path", "converted", "kept"}``.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    names = _unsafe_globals(path)
    obj = _read(path, _old_format_globals()) if _is_old_format(names) else _read(path)
    if not isinstance(obj, dict) or obj.get("format") not in (TRAINING_FORMAT, POLICY_FORMAT):
        raise CheckpointError(f"{path} is not a ks_torchrl checkpoint")
    if not isinstance(obj.get("buffer"), dict) or not names:
        return {"path": str(path), "converted": False, "kept": None}
    obj["buffer"] = plain_buffer_state(obj["buffer"])
    kept = path.with_name(path.name + ".before-convert")
    shutil.copy2(path, kept)
    save_atomic(obj, path)
    return {"path": str(path), "converted": True, "kept": str(kept)}


def git_commit() -> str:
    """The short commit of the code that runs, or for an installed package (outside a checkout of
    the repository) ``ks_torchrl <version>``."""
    root = Path(__file__).resolve().parents[2]
    if not (root / "pyproject.toml").is_file() or not (root / "ks_torchrl").is_dir():
        try:
            return f"ks_torchrl {package_version('ks_torchrl')}"
        except PackageNotFoundError:
            return "unknown"
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True,
                              text=True, timeout=5).stdout.strip() or "unknown"
    except Exception:
        return "unknown"
