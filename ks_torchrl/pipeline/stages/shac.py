"""The ``shac`` stage: the recipe's actor trained by :class:`~ks_torchrl.agents.shac.SHAC` through the
closed loop of the recipe's plant (it uses the model), with the recipe's critic as its value
(asymmetric: sensors and state). Trajectories start from the training bank (and near the target,
as the env's). Its first ``shac.warmup`` iterations train the value only. A memory actor
(``network.memory``) carries its memory across SHAC's windows, and its value's frozen actor is
the actor with its memory at rest (:class:`~ks_torchrl.agents.networks.MemoryAtRest`). Validation, files and
the loop are the apg stage's (:class:`~ks_torchrl.pipeline.stages.apg.APGStage`); its checkpoint
is ``checkpoints/shac.pt``.
"""
from __future__ import annotations

import functools

import torch

from ...agents.networks import MemoryActor, MemoryAtRest
from ...agents.shac import SHAC, make_value
from .apg import APGStage, sample_starts


class SHACStage(APGStage):
    """Iterations of ``shac.*``; a fine-tuning (``stages: [ddpg, shac]``) starts its value from the
    handed-on critic.

    Examples:
        >>> import tempfile
        >>> from ks_torchrl.pipeline.config import load_config
        >>> cfg = load_config("smoke", ["stages=[shac]", "shac.iterations=3", "shac.warmup=1", "shac.batch=2",
        ...                             "shac.horizon=0.5", "shac.value_updates=2", "logger.backend=none"])
        >>> stats = SHACStage(cfg, tempfile.mkdtemp(), log=lambda *a: None).train()
        >>> stats["iterations"]
        2
    """

    name = "shac"

    def make_algorithm(self):
        cfg, s = self.cfg, self.cfg.shac
        base = self.env.base_env
        sampler = functools.partial(sample_starts, base)
        # a memory actor: the closed loop runs its recurrent step, and the value's frozen actor is it at rest
        at_rest = MemoryAtRest(self.actor) if isinstance(self.actor, MemoryActor) else self.actor.module
        value = make_value(self.critic, at_rest, cfg.network.actor_key)
        return SHAC(base.plant, self.policy_module(), value, sampler, reward=base.reward_fn if s.reward == "env" else s.reward,
                    horizon=s.horizon, batch=s.batch, frames=cfg.env.frame_stack, gamma=s.gamma, lmbda=s.lmbda,
                    actor_lr=s.actor_lr, value_lr=s.value_lr, value_updates=s.value_updates, value_batch=s.value_batch,
                    target_alpha=s.target_alpha, grad_clip=s.grad_clip, episode=cfg.env.horizon,
                    policy_input=cfg.network.actor_key, success_distance=cfg.eval.success_distance, tau=s.tau,
                    generator=torch.Generator().manual_seed(cfg.seed))

    def algo_part(self):
        """What the checkpoint's ``"optimizer"`` holds the state of: all of SHAC's (value, target, trajectories)."""
        return self.algo

    def step(self) -> dict:
        return self.algo.step(train_actor=self.loop_iteration >= self.cfg.shac.warmup)


__all__ = ["SHACStage"]
