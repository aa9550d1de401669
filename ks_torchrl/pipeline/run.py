"""The run folder: one object for what a training run writes, shared by every trainer.

``runs/<name>/`` holds ``config.yaml`` (the resolved recipe), ``checkpoints/<stage>.pt`` (what a
resume of each stage needs) and ``checkpoints/<stage>.json`` (a finished stage's figures),
``teacher/`` (the teacher stage's own run folder, where the recipe has one), ``policy.pt`` (the final
actor and critic), ``policy_best.pt`` (the best on the validation bank
so far), ``policy_<stage>.pt`` and ``policy_<stage>_best.pt`` (those of a stage followed by
another), ``eval.json`` (the evaluation at the end) and the logger's files.

Run folders written before the stages had checkpoints of their own hold ``checkpoints/latest.pt``
(the ddpg stage's) and ``checkpoints/apg.pt`` (the apg or the shac stage's, by its ``"stage"``);
:meth:`RunFolder.stage_checkpoints` finds them.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from torchrl.record.loggers import CSVLogger, TensorboardLogger, WandbLogger

import torch

from ..envs.make import VALIDATION_BANK_SEED
from .checkpoint import git_commit, save_atomic, save_policy_file
from .evaluate import validation_score
from .faults import RunLock

CHECKPOINTS = Path("checkpoints")
#: The checkpoints of the older layout, by the stage that wrote them (``apg.pt``: apg or shac).
OLD_CHECKPOINTS = {"ddpg": (CHECKPOINTS / "latest.pt",), "shac": (CHECKPOINTS / "apg.pt",)}


def free_path(root: Path, name: str) -> Path:
    """``root/name``, or ``root/name-2``, ``-3``, ... where taken: how runs and sweeps name their folders."""
    path, k = root / name, 1
    while path.exists():
        k += 1
        path = root / f"{name}-{k}"
    return path


def setup(cfg: DictConfig) -> None:
    """What every trainer does first: the recipe's threads and the global seed."""
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)


class RunFolder:
    """Files of one run: policies, the best validation so far, the checkpoint path, ``eval.json``.

    Examples:
        >>> import tempfile
        >>> from ks_torchrl.pipeline.config import load_config
        >>> cfg = load_config("smoke", [f"run_dir={tempfile.mkdtemp()}"])
        >>> run = RunFolder.new(cfg)
        >>> (run.path / "config.yaml").is_file(), run.path.name
        (True, 'smoke')
    """

    def __init__(self, path, cfg: DictConfig, best_score=None, resume_path=None):
        self.path, self.cfg = Path(path), cfg
        # the folder a stopped run resumes from: its own, or the run it is part of (a teacher's folder)
        self.resume_path = Path(resume_path) if resume_path is not None else self.path
        self.best_score = best_score   # (successes, -mean final distance) of the best validation so far
        self.commit = git_commit()     # of the code that writes the files
        self.lock = RunLock(self.path)

    def acquire(self) -> "RunFolder":
        """Hold the folder's lock (:class:`~ks_torchrl.pipeline.faults.RunLock`) for this process:
        a second process on the same folder refuses in one line."""
        self.lock.acquire()
        return self

    @classmethod
    def new(cls, cfg: DictConfig) -> "RunFolder":
        """A fresh folder ``<run_dir>/<name>`` (``<name>-2``, ... if taken) with ``config.yaml``."""
        path = free_path(Path(cfg.run_dir), cfg.name)
        path.mkdir(parents=True)
        run = cls(path, cfg).acquire()
        try:
            OmegaConf.save(cfg, path / "config.yaml")
        except BaseException:
            run.lock.release()
            raise
        return run

    def stage_checkpoint(self, stage: str) -> Path:
        return self.path / CHECKPOINTS / f"{stage}.pt"

    def stage_checkpoints(self, stages) -> dict:
        """``{stage: path}`` of the checkpoints in the folder of the ``stages`` listed, those of the
        older layout included (their reader checks the ``"stage"`` they hold)."""
        found = {}
        for stage in stages:
            paths = [self.stage_checkpoint(stage)] + [self.path / p for p in OLD_CHECKPOINTS.get(stage, ())]
            found.update({stage: p for p in reversed(paths) if p.is_file()})
        return found

    def stage_record(self, stage: str) -> Path:
        """``checkpoints/<stage>.json``: the figures of a stage that ended (written by the runner)."""
        return self.path / CHECKPOINTS / f"{stage}.json"

    def save_policy(self, actor, critic, frames: int, updates: int, name: str = "policy.pt") -> Path:
        """A policy file; non-finite weights are refused (they never reach a policy file)."""
        bad = [k for k, v in actor.state_dict().items() if v.is_floating_point() and not torch.isfinite(v).all()]
        if bad:
            raise FloatingPointError(f"non-finite actor weights {bad}; {name} was not written")
        return save_policy_file(self.path / name, self.cfg, actor, critic, self.commit, frames, updates)

    def save_checkpoint(self, state: dict, path: Path) -> Path:
        save_atomic(state, path)
        return path

    def resume_command(self) -> str:
        return f"ks-torchrl train resume={self.resume_path}"

    @property
    def teacher_path(self) -> Path:
        """``<run>/teacher``: the run folder of the teacher stage (its recipe, checkpoints, policies, figures)."""
        return self.path / "teacher"

    def validate(self, actor, critic, frames: int, updates: int) -> dict:
        """The deterministic ``actor`` on the validation bank; a new best is saved as ``policy_best.pt``."""
        score, metrics = validation_score(self.cfg, actor, VALIDATION_BANK_SEED)
        if self.best_score is None or tuple(score) > tuple(self.best_score):
            self.best_score = score
            self.save_policy(actor, critic, frames, updates, "policy_best.pt")
        return metrics

    def write_eval(self, result: dict, path: Path | None = None) -> dict:
        """``eval.json`` (or ``path``), written to a temporary file and renamed: a run killed while
        writing it leaves none (a sweep counts a run with an ``eval.json`` as finished)."""
        path = self.path / "eval.json" if path is None else path
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(result, indent=1))
        os.replace(tmp, path)
        return result

    def make_logger(self):
        """TorchRL's logger of ``logger.backend`` writing into the folder (``None`` for ``none``);
        wandb runs offline unless ``logger.wandb_mode=online``."""
        cfg = self.cfg
        backend = cfg.logger.backend
        if backend == "none":
            return None
        if backend == "csv":
            return CSVLogger(exp_name=cfg.name, log_dir=str(self.path))
        if backend == "tensorboard":
            return TensorboardLogger(exp_name=cfg.name, log_dir=str(self.path))
        return WandbLogger(exp_name=cfg.name, offline=cfg.logger.wandb_mode != "online", save_dir=str(self.path),
                           project=cfg.logger.project, mode=cfg.logger.wandb_mode)


__all__ = ["CHECKPOINTS", "OLD_CHECKPOINTS", "RunFolder", "free_path", "setup"]
