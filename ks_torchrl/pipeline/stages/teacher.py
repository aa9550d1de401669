"""The ``teacher`` stage: the full-state teacher of a distillation, trained inside the run.

``stages: [teacher, distill, apg]``: the teacher stage runs the teacher's recipe
(:func:`~ks_torchrl.pipeline.config.teacher_config`: ``teacher.recipe``, by default the run's base
recipe read with ``network.actor_key=state``, with the run's seed, plant, evaluation and logger)
through the runner's own stage loop in the run folder ``<run>/teacher/`` (its ``config.yaml``,
checkpoints, policies, logs and ``eval.json``), then hands its final actor to the distill stage
*as the teacher* (a :class:`~ks_torchrl.pipeline.stages.base.Policy` of role ``"teacher"``), not as
the student's first weights. It uses the model: the teacher reads the simulated state.

Its own checkpoint (``checkpoints/teacher.pt``) only marks that the run is in the teacher; what a
resume needs is in ``<run>/teacher/checkpoints``, and a resume of the run goes on inside the
teacher's stage where it stopped. A stop (SIGTERM, SIGINT), a lost collector worker or a full
disk inside the teacher behave as in any stage, and name the run's ``resume=`` command.
"""
from __future__ import annotations

import time

from omegaconf import DictConfig, OmegaConf

from ..checkpoint import TRAINING_FORMAT, VERSION
from ..config import saved_config, teacher_config
from ..evaluate import load_policy
from ..run import RunFolder
from .base import Policy, StageBase


class TeacherStage(StageBase):
    """The teacher's recipe run in ``<run>/teacher/`` by ``runner``, the function of the runner that
    trains a recipe in a run folder and evaluates it (:func:`ks_torchrl.pipeline.train.run_in`):
    ``runner(cfg, folder, stop, log) -> eval.json``. The runner builds it with that function
    (``nested = True``).

    Examples:
        >>> import tempfile
        >>> from ks_torchrl.pipeline.config import load_config
        >>> from ks_torchrl.pipeline.run import RunFolder
        >>> cfg = load_config("smoke_distill", [f"run_dir={tempfile.mkdtemp()}"])
        >>> stage = TeacherStage(cfg, RunFolder.new(cfg), runner=lambda *a: {})
        >>> stage.teacher.name, stage.folder.path.name, stage.folder.resume_command() == stage.run.resume_command()
        ('smoke_state', 'teacher', True)
    """

    name = "teacher"
    hands_on = "teacher"
    nested = True   # built with the runner's function that runs a recipe in a folder
    folder_name = "teacher"   # the nested run's folder in the run folder

    def __init__(self, cfg: DictConfig, run, log=print, stop=None, policy: Policy | None = None, runner=None):
        super().__init__(cfg, run, log, stop)
        if runner is None:
            raise TypeError("TeacherStage needs runner=: the function that trains a recipe in a run folder "
                            "(ks_torchrl.pipeline.train.run_in)")
        if policy is not None:
            raise ValueError(f"the teacher stage comes first; it was handed {policy.source}")
        self.runner = runner
        # a resumed run's teacher keeps the recipe it was started with (the recipes may have changed since)
        path = self.run.path / self.folder_name
        saved = path / "config.yaml"
        self.teacher = (saved_config(OmegaConf.to_container(OmegaConf.load(saved))) if saved.is_file()
                        else self.nested_config(cfg))
        self.folder = RunFolder(path, self.teacher, resume_path=self.run.path)
        self.actor = self.critic = None
        self.result: dict | None = None

    @staticmethod
    def nested_config(cfg: DictConfig) -> DictConfig:
        """The recipe run in the nested folder: the teacher's (:func:`~ks_torchrl.pipeline.config.teacher_config`)."""
        return teacher_config(cfg)

    @classmethod
    def kept_policy(cls, run: RunFolder):
        """The teacher's final policy: ``<run>/teacher/policy.pt``."""
        return run.teacher_path / "policy.pt"

    def counters(self) -> tuple[int, int]:
        return (self.result or {}).get("frames", 0), (self.result or {}).get("updates", 0)

    # -- checkpoints -----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"format": TRAINING_FORMAT, "version": VERSION, "stage": self.name, "commit": self.run.commit,
                "config": OmegaConf.to_container(self.cfg), "teacher": OmegaConf.to_container(self.teacher)}

    def load_state_dict(self, ckpt: dict) -> None:
        self.load_parts(ckpt, {})   # the stage it was written by; the rest is in the teacher's folder

    def begin(self) -> None:
        """A fresh teacher: its folder with the teacher's recipe, and the mark that the run is in it."""
        self.folder.path.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(self.teacher, self.folder.path / "config.yaml")
        self.save_checkpoint()

    # -- training ----------------------------------------------------------------------------------
    def train(self) -> dict:
        t0 = time.perf_counter()
        self.log(f"teacher stage: recipe {self.teacher.recipe} (stages {list(self.teacher.stages)}, "
                 f"network.actor_key={self.teacher.network.actor_key}) in {self.folder.path}")
        self.result = self.runner(self.teacher, self.folder, self.stop, self.log)
        _, self.actor, self.critic = load_policy(self.kept_policy(self.run))
        return self.summary(time.perf_counter() - t0)

    def hand_on(self) -> Policy:
        return Policy(self.actor.state_dict(), self.critic.state_dict(), str(self.kept_policy(self.run)),
                      self.hands_on)

    def evaluation(self) -> dict | None:
        """The teacher's ``eval.json`` (its final policy on the evaluation bank, and its stages' figures)."""
        return None if self.result is None else dict(self.result)

    def summary(self, wall_s: float = 0.0) -> dict:
        r = self.result or {}
        return {"frames": r.get("frames", 0), "updates": r.get("updates", 0), "validations": r.get("validations"),
                "memory_mb": r.get("resident_memory_mb"), "wall_s": wall_s, "recipe": self.teacher.recipe,
                "stages": r.get("stages", {})}

    def describe(self, stats: dict) -> str:
        r = self.result or {}
        return (f"trained the teacher ({stats['recipe']}: {', '.join(stats['stages'])}) in {stats['wall_s']:.0f} s: "
                f"{r.get('successes')}/{r.get('n')} within {self.cfg.eval.success_within:g}")

    def extra(self, stats: dict) -> dict:
        return {"teacher_wall_s": stats["wall_s"], "teacher_recipe": stats["recipe"]}


__all__ = ["TeacherStage"]
