r"""SHAC (Short-Horizon Actor-Critic; Xu et al. 2022, "Accelerated Policy Learning with Parallel
Differentiable Simulation"): an actor trained by backpropagation through the plant's closed loop
over a short horizon, with a learned value at its end. It uses the model (the solver's exact
gradients) and, for the value, the full state.

``B`` trajectories run side by side and are continued across iterations (each a window of ``K``
control steps of a longer episode, its frame history carried over). An iteration:

1. the actor's window from the current states :math:`v_0` (batch, ``(B, N)``),
   :math:`a_k = \pi_\theta(o_k)`, :math:`v_{k+1} = \Phi(v_k, a_k)`, through
   :func:`~ks_torchrl.plant.closed_loop` with the autograd graph;
2. the actor descends

   .. math:: J(\theta) = -\frac{1}{BK}\sum_b \Big[\sum_{k=0}^{K-1}\gamma^k r_k + \gamma^K V_{\bar\phi}(o_K, v_K)\Big]

   with :math:`r_k` the env's reward of step :math:`k` (or the per-step minimum-time surrogate
   ``-soft_time``), and :math:`V_{\bar\phi}` the target value network; the gradient flows
   through the rewards, the trajectory and the value's inputs;
3. the value :math:`V_\phi` regresses TD(:math:`\lambda`) targets of the same (detached) window,
   from TorchRL's :func:`~torchrl.objectives.value.functional.vec_td_lambda_return_estimate`
   with the target network's values, for ``value_updates`` minibatch steps; the target network
   follows by :math:`\bar\phi \leftarrow \alpha\bar\phi + (1 - \alpha)\phi` (SHAC's soft update);
4. trajectories older than ``episode`` control steps, or whose state is no longer finite, start
   again from ``sampler()``.

A recurrent actor (one with ``initial_memory``, e.g.
:class:`~ks_torchrl.agents.networks.RecurrentPolicy`) carries its memory across the windows as the
frame history is carried: each window starts from the memory the last one ended with (detached:
the gradient is truncated at the window's start, as it is for the state), and a restarted
trajectory starts from the zero memory.

The value is asymmetric: it is the recipe's critic (TorchRL's ``ValueOperator`` on
``network.critic_keys``, the sensor history and the state), read as
:math:`V(o, v) = Q(o, v, \pi_0(o))` with :math:`\pi_0` a frozen copy of the starting actor, so a
DDPG critic is a value to start from (:class:`CriticAsValue`). The actor reads the 8 sensor
frames, or the state (``policy_input="state"``, the full-state diagnostic).

Written here because TorchRL has no trainer that differentiates through an env (its objectives
are model-free); its value operator and TD(λ) estimator are used as they are.
"""
from __future__ import annotations

import copy
import functools
import math
from typing import Callable

import torch
from torchrl.modules import ValueOperator
from torchrl.objectives.value.functional import vec_td_lambda_return_estimate

from ..plant import Plant, closed_loop, frame_histories, soft_time


class CriticAsValue(torch.nn.Module):
    r"""A state value :math:`V(x_1, \dots) = Q(x_1, \dots, \pi_0(x_i))` from a critic network
    ``q`` (inputs, then the action) and a frozen copy of the actor network ``actor`` reading input
    ``actor_index``: a critic trained by DDPG is then a value for the actor it was trained with."""

    def __init__(self, q: torch.nn.Module, actor: torch.nn.Module, actor_index: int):
        super().__init__()
        self.q, self.actor_index = q, int(actor_index)
        self.actor = copy.deepcopy(actor).requires_grad_(False)

    def forward(self, *inputs):
        # the copy's parameters are frozen; the gradient still flows through it to its input
        return self.q(*inputs, self.actor(inputs[self.actor_index]))


def make_value(critic: ValueOperator, actor: torch.nn.Module, actor_key: str) -> ValueOperator:
    """The SHAC value of :class:`CriticAsValue` on the critic's inputs (without ``"action"``)."""
    keys = [k for k in critic.in_keys if k != "action"]
    if actor_key not in keys:
        raise ValueError(f"SHAC's value reads {keys}; it needs the actor's input {actor_key!r} among them "
                         f"(network.critic_keys)")
    return ValueOperator(CriticAsValue(critic.module, actor, keys.index(actor_key)), in_keys=keys,
                         out_keys=["state_value"])


class SHAC:
    """The actor and value optimisers of SHAC over ``policy`` (float32 input -> amplitudes) and
    ``value`` (a :func:`make_value` operator), on ``plant``.

    ``reward(state, action, distance) -> (..., 1)`` is the env's reward; ``reward="soft_time"``
    uses the minimum-time surrogate per step instead (``-soft_time`` of each step's distance).
    The settings are taken as given: their ranges are the recipe check's
    (:func:`~ks_torchrl.pipeline.config.load_config`).

    Examples:
        >>> import torch
        >>> from ks_torchrl.envs import KuramotoSivashinskyEnv
        >>> from ks_torchrl.agents.networks import make_critic
        >>> plant = KuramotoSivashinskyEnv(target="E2").plant
        >>> actor = torch.nn.Sequential(torch.nn.Linear(64, 4), torch.nn.Tanh())
        >>> value = make_value(make_critic(64, 4, in_keys=["state"]), actor, "state")
        >>> near = lambda n: plant.target.expand(n, -1) + 0.1
        >>> shac = SHAC(plant, actor, value, near, reward=lambda s, a, d: -d, horizon=1.0, batch=4,
        ...             policy_input="state", value_updates=2, value_batch=8)
        >>> sorted(shac.step())
        ['final_distance', 'loss', 'resets', 'skipped', 'value_loss']
    """

    def __init__(self, plant: Plant, policy: torch.nn.Module, value: ValueOperator, sampler: Callable[[int], torch.Tensor],
                 reward, horizon: float = 10.0, batch: int = 64, frames: int = 1, gamma: float = 0.99,
                 lmbda: float = 0.95, actor_lr: float = 3e-4, value_lr: float = 1e-3, value_updates: int = 16,
                 value_batch: int = 256, target_alpha: float = 0.2, grad_clip: float = 1.0, episode: int = 200,
                 policy_input: str = "observation", success_distance: float = 0.1, tau: float = 0.25,
                 generator: torch.Generator | None = None):
        self.plant, self.policy, self.value, self.sampler = plant, policy, value, sampler
        self.reward, self.policy_input = reward, policy_input
        self.steps = int(math.ceil(horizon / plant.control_dt))
        self.batch, self.frames, self.episode = int(batch), max(1, int(frames)), int(episode)
        self.gamma, self.lmbda, self.target_alpha, self.grad_clip = float(gamma), float(lmbda), float(target_alpha), float(grad_clip)
        self.value_updates, self.value_batch = int(value_updates), int(value_batch)
        self.success_distance, self.tau = float(success_distance), float(tau)
        self.target_value = copy.deepcopy(value).requires_grad_(False)
        self.value_keys = list(value.in_keys)
        self.actor_optimizer = torch.optim.Adam(policy.parameters(), lr=actor_lr)
        self.value_optimizer = torch.optim.Adam([p for p in value.parameters() if p.requires_grad], lr=value_lr)
        self.generator = generator if generator is not None else torch.Generator().manual_seed(0)
        self.iterations = self.skipped = self.resets = 0
        self.recurrent = hasattr(policy, "initial_memory")
        self.states = self.history = self.age = self.memory = None

    # -- the trajectories --------------------------------------------------------------------------
    def _restart(self, rows: torch.Tensor) -> None:
        n = int(rows.sum())
        if n == 0:
            return
        fresh = self.sampler(n).to(self.plant.device, self.plant.dtype).reshape(n, -1)
        self.states[rows] = fresh
        self.history[rows] = self.plant.observe(fresh).float().repeat(1, self.frames)
        if self.recurrent:
            self.memory[rows] = 0.0
        self.age[rows] = 0
        self.resets += n

    def _ensure_started(self) -> None:
        if self.states is not None:
            return
        self.states = self.sampler(self.batch).to(self.plant.device, self.plant.dtype).reshape(self.batch, -1)
        self.history = self.plant.observe(self.states).float().repeat(1, self.frames)
        if self.recurrent:
            self.memory = self.policy.initial_memory(self.batch, self.plant.device)
        # staggered ages, so that the restarts spread over the iterations
        self.age = torch.randint(0, self.episode, (self.batch,), generator=self.generator).to(self.plant.device)

    def rewards(self, states: torch.Tensor, actions: torch.Tensor, distances: torch.Tensor) -> torch.Tensor:
        """Per-step rewards ``(B, K)`` of the steps into ``states`` ``(B, K, N)`` under ``actions``."""
        if self.reward == "soft_time":   # the objective of each step's distance alone
            per_step = torch.vmap(functools.partial(soft_time, success_distance=self.success_distance, tau=self.tau))
            return -per_step(distances.reshape(-1, 1)).reshape(distances.shape)
        return self.reward(states, actions, distances.unsqueeze(-1))[..., 0].to(distances.dtype)

    def value_inputs(self, states: torch.Tensor, histories: torch.Tensor) -> list:
        by_key = {"state": states.float(), "observation": histories}
        missing = [k for k in self.value_keys if k not in by_key]
        if missing:
            raise ValueError(f"SHAC's value can read 'state' and 'observation', not {missing}")
        return [by_key[k] for k in self.value_keys]

    # -- one iteration -----------------------------------------------------------------------------
    def step(self, train_actor: bool = True) -> dict:
        """One iteration; ``train_actor=False`` trains the value only (a warm-up)."""
        self._ensure_started()
        start, start_history = self.states.detach(), self.history.detach()
        start_memory = self.memory.detach() if self.recurrent else None
        traj, hist, r, ret = self._window(start, start_history, train_actor, start_memory)
        finite = torch.isfinite(ret) & torch.isfinite(traj.states[:, -1]).all(-1)
        if train_actor and finite.any() and not finite.all():
            # a diverged row's NaNs would reach the shared weights through the batched backward
            # (0 * nan): the actor's loss is taken from the window of the finite rows alone
            ret = self._window(start[finite], start_history[finite], True,
                               start_memory[finite] if self.recurrent else None)[3]
        else:
            ret = ret[finite]
        stats = {"loss": float("nan"), "value_loss": float("nan")}
        if train_actor:
            self.actor_optimizer.zero_grad(set_to_none=True)
            norm = torch.tensor(float("nan"))
            if finite.any():
                loss = -ret.mean() / self.steps
                loss.backward()
                norm = torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.grad_clip)
            if torch.isfinite(norm):
                self.actor_optimizer.step()
                self.iterations += 1
                stats["loss"] = float(loss.detach())
            else:   # every row diverged, or the gradient did: no step
                self.skipped += 1
        with torch.no_grad():
            states, hist, r = traj.states.detach(), hist.detach(), r.detach()
            if finite.any():
                stats["value_loss"] = self.fit_value(states[finite], hist[finite], r[finite])
            # the trajectories go on from the window's end; old or diverged ones start again
            self.states, self.history = states[:, -1].clone(), hist[:, -1].clone()
            if self.recurrent:
                self.memory = traj.memory.detach().clone()
            self.age += self.steps
            self._restart((self.age >= self.episode) | ~finite)
        stats.update(final_distance=float(traj.distances[finite, -1].detach().mean()) if finite.any() else float("nan"),
                     skipped=self.skipped, resets=self.resets)
        return stats

    def _window(self, start: torch.Tensor, start_history: torch.Tensor, grad: bool,
                start_memory: torch.Tensor | None = None) -> tuple:
        """The actor's window from ``start`` (and a recurrent actor's ``start_memory``): trajectory,
        frame histories, rewards and the return with the target value at its end."""
        traj = closed_loop(self.plant, start, self.steps, policy=self.policy, frames=self.frames,
                           policy_input=self.policy_input, grad=grad, history=start_history, memory=start_memory)
        hist = frame_histories(traj.observations, self.frames, start_history)          # (B, K+1, F n)
        r = self.rewards(traj.states[:, 1:], traj.actions, traj.distances[:, 1:])        # (B, K)
        with torch.set_grad_enabled(grad):
            end_value = self.target_value.module(*self.value_inputs(traj.states[:, -1], hist[:, -1]))[..., 0]
        discount = self.gamma ** torch.arange(self.steps, dtype=r.dtype, device=r.device)
        return traj, hist, r, (r * discount).sum(-1) + self.gamma ** self.steps * end_value.to(r.dtype)

    def td_targets(self, states: torch.Tensor, hist: torch.Tensor, r: torch.Tensor) -> tuple:
        """Inputs ``(B K, ...)`` and TD(λ) targets ``(B K, 1)`` of a detached window."""
        b, k = r.shape
        inputs = self.value_inputs(states, hist)                         # each (B, K+1, ...)
        next_value = self.target_value.module(*[x[:, 1:] for x in inputs]).float()   # (B, K, 1)
        done = torch.zeros(b, k, 1, dtype=torch.bool, device=r.device)
        target = vec_td_lambda_return_estimate(self.gamma, self.lmbda, next_value, r.float().unsqueeze(-1), done,
                                               done, time_dim=-2)
        return [x[:, :-1].reshape(b * k, -1) for x in inputs], target.reshape(b * k, 1)

    def fit_value(self, states: torch.Tensor, hist: torch.Tensor, r: torch.Tensor) -> float:
        """``value_updates`` minibatch steps of the value on the window's TD(λ) targets, then the
        target network's soft update; the mean squared error of the last step."""
        inputs, target = self.td_targets(states, hist, r)
        n, loss = target.shape[0], torch.tensor(float("nan"))
        with torch.enable_grad():
            for _ in range(self.value_updates):
                idx = torch.randint(0, n, (min(self.value_batch, n),), generator=self.generator).to(target.device)
                loss = (self.value.module(*[x[idx] for x in inputs]) - target[idx]).pow(2).mean()
                self.value_optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.value.parameters(), 10.0)
                self.value_optimizer.step()
        for p, q in zip(self.target_value.parameters(), self.value.parameters()):
            p.mul_(self.target_alpha).add_(q.detach(), alpha=1 - self.target_alpha)
        return float(loss)

    # -- checkpoints ------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"value": self.value.state_dict(), "target_value": self.target_value.state_dict(),
                "actor_optimizer": self.actor_optimizer.state_dict(), "value_optimizer": self.value_optimizer.state_dict(),
                "iterations": self.iterations, "skipped": self.skipped, "resets": self.resets,
                "states": self.states, "history": self.history, "age": self.age, "memory": self.memory,
                "generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.value.load_state_dict(state["value"])
        self.target_value.load_state_dict(state["target_value"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.value_optimizer.load_state_dict(state["value_optimizer"])
        self.iterations, self.skipped, self.resets = state["iterations"], state["skipped"], state["resets"]
        self.states, self.history, self.age = state["states"], state["history"], state["age"]
        self.memory = state.get("memory")
        self.generator.set_state(state["generator"])


__all__ = ["CriticAsValue", "SHAC", "make_value"]
