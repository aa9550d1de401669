"""The ``apg`` stage: the recipe's actor trained by :class:`~ks_torchrl.agents.apg.APG` through the
closed loop of the recipe's plant (it uses the model), from starts of its training bank.

It starts from the policy handed on by the stage before it (a fine-tuning: ``stages: [ddpg, apg]``)
or, as a first stage, from ``apg.init`` (a policy file or a shipped name) or from scratch. Its
state (actor, optimizer, iteration, generators, best validation) is written to
``checkpoints/apg.pt`` at each validation and when a stop is requested.
"""
from __future__ import annotations

import time

import torch
from omegaconf import DictConfig, OmegaConf

from ...agents.apg import APG
from ...agents.ddpg import make_actor_critic
from ...agents.networks import AgentsPolicy, MemoryActor, RecurrentPolicy
from ...envs.make import local_policy, make_env
from ...transforms import ActuatorAgents
from ..checkpoint import POLICY_FORMAT, TRAINING_FORMAT, VERSION, load_checked
from ..shipped import policy_file
from .base import Policy, StageBase


def sample_starts(base, n: int) -> torch.Tensor:
    """``n`` starts from the env's sampler (training bank and near-target starts), ``(n, *state_shape)``."""
    return base.initial.sample(n, base.rng).to(base.device, base.plant.dtype).reshape(-1, *base.plant.state_shape)


class APGStage(StageBase):
    """Iterations of ``apg.*`` through the differentiable closed loop; same validation and files as
    the other stages. Subclasses (:class:`~ks_torchrl.pipeline.stages.shac.SHACStage`) change the
    algorithm (``make_algorithm``, ``step``) and keep the loop, the files and the checkpoints.

    Examples:
        >>> import tempfile
        >>> from ks_torchrl.pipeline.config import load_config
        >>> cfg = load_config("smoke", ["stages=[apg]", "apg.iterations=2", "apg.batch=2",
        ...                             "apg.horizon=1.0", "logger.backend=none"])
        >>> stats = APGStage(cfg, tempfile.mkdtemp(), log=lambda *a: None).train()
        >>> stats["iterations"]
        2
    """

    name = "apg"

    def __init__(self, cfg: DictConfig, run, log=print, stop=None, policy: Policy | None = None):
        super().__init__(cfg, run, log, stop)
        self.fine_tuning = policy is not None   # of the policy a stage before this one hands on
        settings = cfg[self.name]
        self.env = make_env(cfg, batch=settings.batch)          # its plant and its sampler: the training bank
        self.actor, self.critic = make_actor_critic(cfg, self.env)
        if policy is None and settings.init:   # a first stage's start: a policy file, or a shipped name
            ckpt = load_checked(policy_file(settings.init) or settings.init, POLICY_FORMAT,
                                required=("config", "actor", "critic"))
            policy = Policy(ckpt["actor"], ckpt["critic"], f"{self.name}.init={settings.init}")
        self.start_from(policy)
        self.algo = self.make_algorithm()
        self.loop_iteration, self.history = 0, []

    def make_algorithm(self):
        cfg, a = self.cfg, self.cfg.apg
        return APG(self.env.base_env.plant, self.policy_module(), horizon=a.horizon, frames=cfg.env.frame_stack,
                   objective=a.objective, action_cost=cfg.env.action_cost, success_distance=cfg.eval.success_distance,
                   tau=a.tau, lr=a.lr, grad_clip=cfg.optim.grad_clip, policy_input=cfg.network.actor_key,
                   per_actuator=local_policy(cfg))

    def policy_module(self):
        """The actor as the closed loop calls it: its network, a memory actor's step on plain tensors,
        or a local actor's shared net over each actuator's window (the env's ``ActuatorAgents``)."""
        if isinstance(self.actor, MemoryActor):
            return RecurrentPolicy(self.actor)
        if local_policy(self.cfg):
            agents = next(t for t in self.env.transform if isinstance(t, ActuatorAgents))
            return AgentsPolicy.of(agents, self.actor.module)
        return self.actor.module

    def counters(self) -> tuple[int, int]:
        return 0, self.algo.iterations

    # -- checkpoints -----------------------------------------------------------------------------
    def algo_part(self):
        """What the checkpoint's ``"optimizer"`` holds the state of: APG's optimizer."""
        return self.algo.optimizer

    def state_dict(self) -> dict:
        return {"format": TRAINING_FORMAT, "version": VERSION, "stage": self.name, "commit": self.run.commit,
                "config": OmegaConf.to_container(self.cfg), "loop_iteration": self.loop_iteration,
                "iterations": self.algo.iterations, "skipped": self.algo.skipped, "validations": self.validations,
                "history": self.history, "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "optimizer": self.algo_part().state_dict(), "torch_rng": torch.get_rng_state(),
                "env_rng": self.env.base_env.rng.get_state(), "best_score": self.run.best_score}

    def load_state_dict(self, ckpt: dict) -> None:
        self.load_parts(ckpt, {"actor": self.actor, "critic": self.critic, "optimizer": self.algo_part()})
        torch.set_rng_state(ckpt["torch_rng"])
        self.env.base_env.rng.set_state(ckpt["env_rng"])
        self.loop_iteration, self.validations, self.history = ckpt["loop_iteration"], ckpt["validations"], ckpt["history"]
        self.algo.iterations, self.algo.skipped = ckpt["iterations"], ckpt["skipped"]
        self.run.best_score = ckpt["best_score"]

    # -- iterations --------------------------------------------------------------------------------
    def begin(self) -> None:
        """A fresh fine-tuning stage: its best validated policy starts as the policy handed in, so it
        is never worse than it."""
        if self.fine_tuning and self.cfg[self.name].validate_every > 0:
            self.validate()

    def step(self) -> dict:
        return self.algo.step(sample_starts(self.env.base_env, self.cfg.apg.batch))

    def train(self) -> dict:
        a = self.cfg[self.name]
        t0 = time.perf_counter()
        while self.loop_iteration < a.iterations:
            it = self.loop_iteration
            stats = self.step()
            self.history.append(stats["loss"])
            self.loop_iteration += 1
            if a.validate_every > 0 and (it + 1) % a.validate_every == 0:
                stats.update(self.validate())
                self.save_checkpoint()
            if it % 10 == 0 or it == a.iterations - 1 or "val/successes" in stats:   # validations always
                self.log(f"{self.name} iteration {it}: " + ", ".join(f"{k} {v:.4g}" for k, v in stats.items()))
            if self.stop_requested and self.loop_iteration < a.iterations:
                raise self.stopped(f" at {self.name.upper()} iteration {self.loop_iteration}/{a.iterations}")
        self.save_checkpoint()   # the stage's end: a resume in a later stage finds it ended
        self.save_policy()
        return self.summary(time.perf_counter() - t0)

    def summary(self, wall_s: float = 0.0) -> dict:
        return {"iterations": self.algo.iterations, "skipped": self.algo.skipped, "validations": self.validations,
                "frames": 0, "updates": self.algo.iterations, "wall_s": wall_s, "loss": self.history}

    def describe(self, stats: dict) -> str:
        return f"trained {stats['iterations']} {self.name.upper()} iterations in {stats['wall_s']:.0f} s"

    def extra(self, stats: dict) -> dict:
        return {f"{self.name}_{key}": stats[key] for key in ("iterations", "skipped", "wall_s")}


__all__ = ["APGStage", "sample_starts"]
