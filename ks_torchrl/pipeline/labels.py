"""Labels files: the (sensor window, teacher action) pairs of a distillation, ``labels.pt`` of a run
folder and ``ks_torchrl/data/labels/<T>.pt`` (E1, E3) shipped, read without running code.
"""
from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict

from .checkpoint import VERSION, save_atomic
from .schema import RecipeError, require_labels

LABELS_FORMAT = "ks_torchrl-labels"
LABEL_KEYS = ("observation", "action", "distance")


def load_labels(source: str, n_obs: int, n_act: int, target: str | None = None) -> TensorDict:
    """The labelled pairs of a labels file (or of a shipped target's, ``"E1"``), checked against
    the actor's input and output sizes, the recipe's target, and for finite values; every problem
    is one :class:`~ks_torchrl.pipeline.checks.RecipeError` line naming the value."""
    path = require_labels(source)
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:   # truncated, foreign, unpicklable: one line
        raise RecipeError(f"distill.labels={source!r}: {path} cannot be read ({type(err).__name__})") from None
    if not isinstance(data, dict) or data.get("format") != LABELS_FORMAT or any(k not in data for k in LABEL_KEYS):
        raise RecipeError(f"distill.labels={source!r}: {path} is not a labels file")
    if target is not None and data.get("target", target) != target:
        raise RecipeError(f"distill.labels={source!r}: labels of {data['target']}, the recipe's target is {target}")
    td = TensorDict({k: data[k] for k in LABEL_KEYS}, batch_size=[data["action"].shape[0]])
    if td["observation"].shape[-1] != n_obs or td["action"].shape[-1] != n_act:
        raise RecipeError(f"distill.labels={source!r}: pairs of {td['observation'].shape[-1]} inputs and "
                          f"{td['action'].shape[-1]} actions, the recipe's actor has {n_obs} and {n_act}")
    if not all(torch.isfinite(v).all() for v in td.values()):
        raise RecipeError(f"distill.labels={source!r}: {path} holds non-finite pairs")
    return td


def save_labels(path: Path, data: TensorDict, cfg: DictConfig, commit: str) -> Path:
    save_atomic({"format": LABELS_FORMAT, "version": VERSION, "commit": commit, "target": cfg.env.target,
                 "distill": OmegaConf.to_container(cfg.distill), **{k: data[k].clone() for k in LABEL_KEYS}}, path)
    return path


__all__ = ["LABEL_KEYS", "LABELS_FORMAT", "load_labels", "save_labels"]
