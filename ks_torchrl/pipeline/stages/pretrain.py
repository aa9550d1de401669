"""The ``pretrain`` stage: the run's actor trained first by another recipe, on that recipe's plant.

``stages: [pretrain, apg]`` with ``pretrain.recipe: L22_E2_local``: a local policy learns where it
learns best (the tiled E2 of ``L88_E2`` at L = 22, with 4 actuators, where the full-state teacher
and its distillation reach E2), then runs on the run's plant, which has more actuators: the shared
weights do not depend on the agent count. The stage runs the pretrain recipe
(:func:`~ks_torchrl.pipeline.config.pretrain_config`: its own plant, evaluation and stages, the
run's seed, threads and logger) through the runner's stage loop in ``<run>/pretrain/``, as the
teacher stage runs its recipe (:mod:`ks_torchrl.pipeline.stages.teacher`: the same nesting, stops
and resume), then loads its final weights into the run's actor and critic, built for the run's
plant, and hands them on as the next stage's start (or, as the last stage, they are the run's
policy). It uses the model where the pretrain recipe's stages do.
"""
from __future__ import annotations

import time

from omegaconf import DictConfig

from ...agents.ddpg import make_actor_critic
from ...envs.make import make_env
from ...envs.systems import get_system
from ..checkpoint import POLICY_FORMAT, load_checked
from ..config import pretrain_config
from .base import Policy, StageBase
from .teacher import TeacherStage


class PretrainStage(TeacherStage):
    """``pretrain.recipe`` run in ``<run>/pretrain/`` by ``runner`` (as :class:`TeacherStage`); its
    final policy, rebuilt for the run's plant, is this stage's policy.

    Examples:
        >>> import tempfile
        >>> from ks_torchrl.pipeline.config import load_config
        >>> from ks_torchrl.pipeline.run import RunFolder
        >>> cfg = load_config("smoke_local", ["stages=[pretrain]", "pretrain.recipe=smoke_local", f"run_dir={tempfile.mkdtemp()}",
        ...                                   "pretrain.overrides=[env.L=22.0,env.N=64,env.n_actuators=4,env.n_sensors=4]"])
        >>> stage = PretrainStage(cfg, RunFolder.new(cfg), runner=lambda *a: {})
        >>> stage.teacher.env.n_actuators, stage.folder.path.name
        (4, 'pretrain')
    """

    name = "pretrain"
    hands_on = "start"
    folder_name = "pretrain"

    @staticmethod
    def nested_config(cfg: DictConfig) -> DictConfig:
        return pretrain_config(cfg)

    kept_policy = classmethod(StageBase.kept_policy.__func__)   # policy_pretrain.pt, as any stage's

    def train(self) -> dict:
        t0 = time.perf_counter()
        e = self.teacher.env
        plant = (f"box {e.box[0]:.4g} x {e.box[1]:.4g}, grid {e.grid[0]} x {e.grid[1]}, "
                 f"{e.actuator_lattice[0]} x {e.actuator_lattice[1]} actuators" if get_system(e.system).plane
                 else f"L = {e.L:g}, {e.n_actuators} actuators")
        self.log(f"pretrain stage: recipe {self.teacher.recipe} (stages {list(self.teacher.stages)}, {plant}) "
                 f"in {self.folder.path}")
        self.result = self.runner(self.teacher, self.folder, self.stop, self.log)
        path = self.folder.path / "policy.pt"
        ckpt = load_checked(path, POLICY_FORMAT, required=("config", "actor", "critic"))
        self.actor, self.critic = make_actor_critic(self.cfg, make_env(self.cfg, batch=1))   # the run's plant
        self.start_from(Policy(ckpt["actor"], ckpt["critic"], str(path)))
        self.save_policy()
        return self.summary(time.perf_counter() - t0)

    def hand_on(self) -> Policy:
        return StageBase.hand_on(self)   # the rebuilt weights, as the next stage's start

    def evaluation(self) -> dict | None:
        return None   # the runner evaluates the rebuilt policy on the run's plant

    def describe(self, stats: dict) -> str:
        r = self.result or {}
        return (f"pretrained ({stats['recipe']}: {', '.join(stats['stages'])}) in {stats['wall_s']:.0f} s: "
                f"{r.get('successes')}/{r.get('n')} within {self.teacher.eval.success_within:g} on its own plant")

    def extra(self, stats: dict) -> dict:
        return {"pretrain_wall_s": stats["wall_s"], "pretrain_recipe": stats["recipe"],
                "pretrain_evaluation": {k: (self.result or {}).get(k) for k in ("successes", "reached", "n",
                                                                                "time_median")}}


__all__ = ["PretrainStage"]
