r"""Analytic policy gradient (APG): an actor trained by backpropagation through the plant's
differentiable closed loop. It uses the model (the solver's exact gradients).

From a batch of starts :math:`v_0`, :func:`~ks_torchrl.plant.closed_loop` runs ``horizon`` time
units of

.. math:: o_k = \mathrm{sensors}(v_k),\quad a_k = \pi_\theta(o_{k-F+1}, \dots, o_k),\quad
          v_{k+1} = \Phi(v_k, a_k),

and :class:`APG` descends

.. math:: J(\theta) = \frac1K \sum_{k=1}^{K} \Big[\ell(d(t_k)) + c\,|a_{k-1}|^2\Big]

with :math:`\ell` the objective of :mod:`~ks_torchrl.plant.objectives` (``log_distance``, or the
minimum-time surrogate ``soft_time``) and ``c`` the action cost (with ``per_actuator``, of the mean
over the actuators instead of the sum: a local policy's trade-off, each agent's reward weighing
its own amplitude against its cell's distance), with the gradient of the whole
trajectory from ``torch.autograd`` through the solver (truncated backpropagation through time
over the horizon). The history reproduces TorchRL's ``CatFrames``, so the trained actor runs
unchanged in the env; with ``policy_input="state"`` the actor reads the full state instead (the
env's ``"state"``), a diagnostic that separates what the sensors allow from what the learning finds.

Written here because TorchRL has no trainer that differentiates through an env (its objectives
are model-free). A step whose loss or gradient is not finite (the chaotic loop can blow up over
a long horizon) changes nothing and is counted (``skipped``).
"""
from __future__ import annotations

import math

import torch

from ..plant import Plant, Trajectory, closed_loop, objective


class APG:
    """One optimiser over the parameters of ``policy`` (a module: float32 inputs -> amplitudes).

    Examples:
        >>> import torch
        >>> from ks_torchrl.envs import KuramotoSivashinskyEnv
        >>> plant = KuramotoSivashinskyEnv(target="E2").plant
        >>> net = torch.nn.Sequential(torch.nn.Linear(4, 4), torch.nn.Tanh())
        >>> apg = APG(plant, net, horizon=1.0, lr=1e-3)
        >>> stats = apg.step(plant.target.expand(2, -1) + 0.1)
        >>> sorted(stats)
        ['final_distance', 'loss', 'skipped']
    """

    def __init__(self, plant: Plant, policy: torch.nn.Module, horizon: float, frames: int = 1,
                 objective: str = "log_distance", action_cost: float = 0.0, success_distance: float = 0.1,
                 tau: float = 0.25, lr: float = 1e-3, grad_clip: float = 1.0, policy_input: str = "observation",
                 per_actuator: bool = False):
        self.plant, self.policy, self.frames = plant, policy, max(1, int(frames))
        self.per_actuator = bool(per_actuator)
        self.policy_input = policy_input   # "state": a full-state actor (a diagnostic of the learner)
        self.steps = int(math.ceil(horizon / plant.control_dt))
        self.objective_name, self.action_cost = objective, float(action_cost)
        self.success_distance, self.tau, self.grad_clip = float(success_distance), float(tau), float(grad_clip)
        self.optimizer = torch.optim.Adam(policy.parameters(), lr=lr)
        self.iterations = self.skipped = 0

    def rollout(self, starts: torch.Tensor, grad: bool = True) -> Trajectory:
        """The closed loop of the policy from ``starts`` ``(B, N)`` over the horizon; a recurrent
        policy (one with ``initial_memory``, e.g. :class:`~ks_torchrl.agents.networks.RecurrentPolicy`)
        starts from its zero memory and is differentiated through it."""
        memory = (self.policy.initial_memory(starts.shape[0], starts.device)
                  if hasattr(self.policy, "initial_memory") else None)
        return closed_loop(self.plant, starts, self.steps, policy=self.policy, frames=self.frames,
                           policy_input=self.policy_input, grad=grad, memory=memory)

    def loss(self, distance: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """:math:`J` of distances ``(B, K)`` after each step and the actions ``(B, K, n)`` that led there."""
        power = action.pow(2).mean(-1) if self.per_actuator else action.pow(2).sum(-1)
        cost = (self.action_cost * power).to(distance.dtype).mean()
        return objective(self.objective_name, distance, self.success_distance, self.tau) + cost

    def step(self, starts: torch.Tensor) -> dict:
        traj = self.rollout(starts)
        loss = self.loss(traj.distances[:, 1:], traj.actions)
        self.optimizer.zero_grad(set_to_none=True)
        if torch.isfinite(loss):
            loss.backward()
            norm = torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.grad_clip)
            if torch.isfinite(norm):
                self.optimizer.step()
                self.iterations += 1
                return {"loss": float(loss.detach()), "final_distance": float(traj.distances[:, -1].detach().mean()),
                        "skipped": self.skipped}
            self.optimizer.zero_grad(set_to_none=True)
        self.skipped += 1   # a diverged trajectory or gradient: no step, nothing learned from it
        return {"loss": float("nan"), "final_distance": float("nan"), "skipped": self.skipped}


__all__ = ["APG"]
