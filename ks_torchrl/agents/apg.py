r"""Analytic policy gradient (APG): the recipe's actor trained by backpropagation through the
differentiable closed loop, a sensor-feedback reference for DDPG.

The actor is the one DDPG trains (same network, same inputs: the frame history of the 4
sensors, centred on the target's readings), and so is the plant (the recipe's env: solver,
actuators, sensors, training bank with its near-target share). Each iteration draws ``apg.batch``
starts, closes the loop for ``apg.horizon`` time units,

.. math:: o_k = \mathrm{sensors}(v_k),\quad a_k = \pi_\theta(o_{k-F+1}, \dots, o_k),\quad
          v_{k+1} = \Phi(v_k, a_k),

and descends

.. math:: J(\theta) = \frac1K \sum_{k=1}^{K} \Big[\log\big(d(t_k) + 10^{-3}\big) + c\,|a_{k-1}|^2\Big]

(the reward of the recipes without its scale: ``log_distance`` with ``env.action_cost`` c; or,
with ``apg.objective=soft_time``, the minimum-time surrogate of :func:`ks_torchrl.optimal.soft_time`
plus the same action cost), with
the gradient of the whole trajectory from ``torch.autograd`` through the solver (truncated
backpropagation through time over the horizon). What it tells: a policy of the same inputs
trained with the model's exact gradients; the gap between it and DDPG on the same starts is
what DDPG's learning leaves, the gap between it and the full-state reference what the sensors
leave.

Written here because TorchRL has no trainer that differentiates through an env (its
objectives are model-free); the loop is CleanRL-style, read top to bottom. The history
reproduces TorchRL's ``CatFrames`` (oldest first, padded with the first reading at a start), so
the trained actor runs unchanged in the env and in ``ks-torchrl evaluate``. Sensor noise and
observation delay are not modelled here: recipes with them are refused.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import torch
from omegaconf import DictConfig

from ..checkpoint import git_commit, save_policy_file
from ..envs.rewards import rms_distance
from .ddpg import VALIDATION_BANK_SEED, make_actor_critic, make_env


class APGTrainer:
    """Builds the env and the actor from a recipe (``loss.algorithm=apg``) and runs :meth:`train`.

    Examples:
        >>> from ks_torchrl.config import load_config
        >>> import tempfile
        >>> cfg = load_config("smoke", ["loss.algorithm=apg", "apg.iterations=2", "apg.batch=2",
        ...                             "apg.horizon=1.0", "logger.backend=none"])
        >>> stats = APGTrainer(cfg, tempfile.mkdtemp(), log=lambda *a: None).train()
        >>> stats["iterations"]
        2
    """

    def __init__(self, cfg: DictConfig, run_dir, log=print):
        # what it cannot model (sensor noise, delay, a state actor) is refused by the recipe check
        self.cfg, self.run_dir, self.log = cfg, Path(run_dir), log
        if cfg.threads > 0:
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        self.env = make_env(cfg, batch=cfg.apg.batch)          # its sampler: the training bank
        self.actor, self.critic = make_actor_critic(cfg, self.env)
        if cfg.apg.init:
            self._load_actor(cfg.apg.init)
        self.optimizer = torch.optim.Adam(self.actor.parameters(), lr=cfg.apg.lr)
        self.iterations = 0
        self.commit = git_commit()   # of the code that starts the run
        self.best_score = None
        self.history = []

    def _load_actor(self, path: str) -> None:
        """The actor (and critic) of policy file ``path`` (``apg.init``)."""
        from ..checkpoint import POLICY_FORMAT, load_checked

        ckpt = load_checked(path, POLICY_FORMAT, required=("config", "actor", "critic"))
        self.load_weights(ckpt["actor"], ckpt["critic"], f"apg.init={path}")

    def load_weights(self, actor_state: dict, critic_state: dict, source: str) -> None:
        """Start from a controller trained otherwise (e.g. by DDPG): APG then fine-tunes its actor
        through the closed loop; the critic is only kept for the policy file."""
        try:
            self.actor.load_state_dict(actor_state)
            self.critic.load_state_dict(critic_state)
        except RuntimeError as err:
            raise ValueError(f"{source}: its networks do not fit this recipe's: {err}") from None

    # -- the differentiable closed loop ---------------------------------------------------------
    def closed_loop(self, v: torch.Tensor):
        """Distances ``(B, K)`` and actions ``(B, K, n_act)`` of the loop from states ``v``, with gradients."""
        base, cfg = self.env.base_env, self.cfg
        frames = max(1, cfg.env.frame_stack)
        steps = int(math.ceil(cfg.apg.horizon / base.control_dt))
        net = self.actor.module
        reading = base.sensors(v).float()
        history = [reading] * frames
        distances, actions = [], []
        for _ in range(steps):
            a = net(torch.cat(history[-frames:], dim=-1))
            v = base.solver.advance(v, base.control_interval, base.actuators.forcing(a.to(base.solver.dtype)))
            distances.append(rms_distance(v, base.target)[..., 0])
            actions.append(a)
            history.append(base.sensors(v).float())
        return torch.stack(distances, 1), torch.stack(actions, 1)

    def objective(self, distance, action):
        cost = (self.cfg.env.action_cost * action.pow(2).sum(-1)).to(distance.dtype).mean()
        if self.cfg.apg.objective == "soft_time":
            from ..optimal import soft_time

            return soft_time(distance, self.cfg.eval.success_distance, self.cfg.apg.tau) + cost
        return torch.log(distance + 1e-3).mean() + cost

    def step(self) -> dict:
        base = self.env.base_env
        v0 = base.initial.sample(self.cfg.apg.batch, base.rng).to(base.device, base.solver.dtype)
        distance, action = self.closed_loop(v0.reshape(-1, base.solver.grid.N))
        loss = self.objective(distance, action)
        self.optimizer.zero_grad(set_to_none=True)
        if not torch.isfinite(loss):   # a diverged trajectory: no step, nothing learned from NaNs
            return {"loss": float("nan"), "skipped": 1}
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.actor.parameters(), self.cfg.optim.grad_clip)
        self.optimizer.step()
        self.iterations += 1
        return {"loss": float(loss.detach()), "final_distance": float(distance[:, -1].detach().mean()),
                "skipped": 0}

    # -- the loop, with validation and the same files as the DDPG trainer ---------------------
    def validate(self) -> dict:
        from ..evaluate import validation_score

        score, metrics = validation_score(self.cfg, self.actor, VALIDATION_BANK_SEED)
        if self.best_score is None or score > tuple(self.best_score):
            self.best_score = score
            self.save_policy("policy_best.pt")
        return metrics

    def save_policy(self, name: str = "policy.pt") -> Path:
        return save_policy_file(self.run_dir / name, self.cfg, self.actor, self.critic, self.commit, 0,
                                self.iterations)

    def train(self) -> dict:
        a = self.cfg.apg
        t0 = time.perf_counter()
        for it in range(a.iterations):
            stats = self.step()
            self.history.append(stats["loss"])
            if a.validate_every > 0 and (it + 1) % a.validate_every == 0:
                stats.update(self.validate())
            if it % 10 == 0 or it == a.iterations - 1 or "val/successes" in stats:   # validations always
                self.log(f"apg iteration {it}: " + ", ".join(f"{k} {v:.4g}" for k, v in stats.items()))
        self.save_policy()
        return {"iterations": self.iterations, "frames": 0, "updates": self.iterations,
                "wall_s": time.perf_counter() - t0, "loss": self.history}


__all__ = ["APGTrainer"]
