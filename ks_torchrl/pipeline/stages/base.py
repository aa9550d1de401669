"""The stage protocol: what every training stage (``ddpg``, ``apg``, ``shac``, ``distill``) is to the
runner (:func:`ks_torchrl.pipeline.train.train`).

A stage is built from the validated recipe, the run folder, the log, the run's stop request and
the policy the previous stage hands on (``None`` for a first stage)::

    stage = Stage(cfg, run, log=log, stop=stop, policy=handed_on)
    stage.load_state_dict(ckpt)        # a resumed run: where it stopped (checkpoints/<name>.pt)
    stage.begin()                      # or a fresh one: what it does before its first step
    stats = stage.train()              # to the end; writes policy.pt; "frames", "updates", "wall_s", ...
    stage.describe(stats), stage.extra(stats)   # its log line, and what eval.json records of it
    stage.actor, stage.critic          # the policy it hands on (stage.hand_on())
    stage.state_dict()                 # what checkpoints/<name>.pt holds

``train`` writes the stage's checkpoint on its schedule and, when the stop request is set (SIGTERM,
SIGINT), at the next safe point, then raises :class:`~ks_torchrl.pipeline.faults.Interrupted` whose
message is the ``resume=`` command (:meth:`StageBase.stopped`). :class:`StageBase` holds what every
stage shares: the run folder, the checkpoint's path, validation and policy files, the start from a
handed-on policy, and the stop message.
"""
from __future__ import annotations

from pathlib import Path
from typing import ClassVar, NamedTuple, Protocol

from omegaconf import DictConfig

from ..checkpoint import CheckpointError
from ..faults import Interrupted, StopRequest
from ..run import RunFolder, setup


class Policy(NamedTuple):
    """A policy handed from one stage to the next: the actor's and the critic's weights, where they
    come from, and its role: ``"start"`` (the next stage starts from these weights) or ``"teacher"``
    (the teacher stage's full-state actor, which the distill stage imitates; ``source`` is its policy file)."""
    actor: dict
    critic: dict
    source: str
    role: str = "start"


class Stage(Protocol):
    name: ClassVar[str]                 # its name in ``stages:`` and its checkpoint's: checkpoints/<name>.pt
    actor: object
    critic: object

    def __init__(self, cfg: DictConfig, run: RunFolder, log=print, stop: StopRequest | None = None,
                 policy: Policy | None = None) -> None: ...

    def begin(self) -> None: ...

    def hand_on(self) -> Policy: ...

    def train(self) -> dict: ...

    def summary(self, wall_s: float = 0.0) -> dict: ...

    def describe(self, stats: dict) -> str: ...

    def extra(self, stats: dict) -> dict: ...

    def state_dict(self) -> dict: ...

    def load_state_dict(self, ckpt: dict) -> None: ...


class StageBase:
    """What the stages share. A subclass builds its networks in ``__init__`` (after
    ``super().__init__``), calls :meth:`start_from` with the handed-on policy, then builds the parts
    that read the networks' weights (an optimiser, a frozen copy); it defines ``counters()``
    (frames, updates) for its policy files and validations."""

    name: ClassVar[str] = ""
    #: The role of the policy it hands on (:class:`Policy`).
    hands_on: ClassVar[str] = "start"

    def __init__(self, cfg: DictConfig, run, log=print, stop: StopRequest | None = None):
        self.cfg, self.log, self.stop = cfg, log, stop
        self.run = run if isinstance(run, RunFolder) else RunFolder(run, cfg)
        setup(cfg)
        self.validations = 0

    # -- the policy ------------------------------------------------------------------------------
    def start_from(self, policy: Policy | None) -> None:
        """Start from a controller trained otherwise (a previous stage, or a policy file)."""
        if policy is None:
            return
        try:
            self.actor.load_state_dict(policy.actor)
            self.critic.load_state_dict(policy.critic)
        except RuntimeError as err:
            raise ValueError(f"{policy.source}: its networks do not fit this recipe's: {err}") from None

    def begin(self) -> None:
        """What a fresh (not resumed) stage does before its first step: nothing here."""

    def extra(self, stats: dict) -> dict:
        """What ``eval.json`` records of the stage's statistics beside the evaluation: nothing here."""
        return {}

    def hand_on(self) -> Policy:
        return Policy(self.actor.state_dict(), self.critic.state_dict(), f"the {self.name} stage", self.hands_on)

    @classmethod
    def kept_policy(cls, run: RunFolder) -> Path:
        """Where the runner keeps the final policy of this stage when another follows it."""
        return run.path / f"policy_{cls.name}.pt"

    def evaluation(self) -> dict | None:
        """The stage's own evaluation of the policy it hands on, where it has one (``None``: the runner evaluates)."""
        return None

    def counters(self) -> tuple[int, int]:
        raise NotImplementedError

    def save_policy(self, name: str = "policy.pt") -> Path:
        return self.run.save_policy(self.actor, self.critic, *self.counters(), name)

    def validate(self) -> dict:
        """The deterministic actor on the validation bank (a new best is ``policy_best.pt``)."""
        self.validations += 1
        return self.run.validate(self.actor, self.critic, *self.counters())

    # -- checkpoints -----------------------------------------------------------------------------
    @property
    def checkpoint(self) -> Path:
        return self.run.stage_checkpoint(self.name)

    def save_checkpoint(self) -> Path:
        return self.run.save_checkpoint(self.state_dict(), self.checkpoint)

    def load_parts(self, ckpt: dict, parts: dict) -> None:
        """``parts[name].load_state_dict(ckpt[name])`` for each; a checkpoint of other parts is a
        :class:`CheckpointError` naming the stage and what does not fit."""
        try:
            stage = ckpt.get("stage", self.name)
            if stage != self.name:
                raise ValueError(f"it is a {stage!r} stage's checkpoint")
            for name, part in parts.items():
                part.load_state_dict(ckpt[name])
        except (RuntimeError, KeyError, ValueError) as err:
            raise CheckpointError(f"{self.name} checkpoint does not fit this recipe's parts: {err}") from None

    # -- stopping --------------------------------------------------------------------------------
    @property
    def stop_requested(self) -> bool:
        return self.stop is not None and self.stop.requested

    def stopped(self, where: str, path: Path | None = None) -> Interrupted:
        """The :class:`Interrupted` of a stop at ``where`` (its checkpoint written now unless ``path``)."""
        path = self.save_checkpoint() if path is None else path
        return Interrupted(self.stop.signum, f"stopped by {self.stop.name}{where}; checkpoint in {path}; "
                           f"resume with: {self.run.resume_command()}")


__all__ = ["Policy", "Stage", "StageBase"]
