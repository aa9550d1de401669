r"""Distillation of a full-state teacher into the sensor policy by dataset aggregation (DAgger,
Ross, Gordon & Bagnell 2011). It uses the model when the teacher does (the MPC of
:mod:`~ks_torchrl.agents.mpc`: the solver's dynamics, its gradients and the true state).

One round, from a batch of starts :math:`v_0`:

.. math:: o_k = \mathrm{sensors}(v_k),\quad a^\star_k = \pi^\star(v_k),\quad
          a_k = \begin{cases} a^\star_k & \text{with probability } \beta\\
                               \pi_\theta(o_{k-F+1},\dots,o_k) & \text{otherwise}\end{cases},\quad
          v_{k+1} = \Phi(v_k, a_k):

the plant runs under the mixture of the teacher and the student (round 0: :math:`\beta = 1`,
the teacher's own trajectories; later rounds: the states that the student itself visits), each
visited state is labelled with the teacher's action :math:`a^\star_k`, the pairs
:math:`(o_{k-F+1..k}, a^\star_k)` join a TorchRL replay buffer, and the student regresses on
everything gathered so far, :math:`\min_\theta \mathbb{E}\,|\pi_\theta(o) - a^\star|^2`.
The teacher runs along the trajectory that is actually taken, so a receding-horizon teacher's
plan is refined from the state each label is for (its warm start stays valid, since it is
re-optimised from that state).

The history is that of :func:`~ks_torchrl.plant.closed_loop` and of TorchRL's ``CatFrames`` in
the env, so the distilled actor runs unchanged in the env. The replay buffer is TorchRL's; the
aggregation loop is written here because TorchRL has no imitation-learning trainer.
"""
from __future__ import annotations

import time

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from ..plant import Plant


class DAgger:
    """Student ``policy`` (a module: float32 sensor history ``(B, F * n_sensors)`` -> amplitudes)
    distilled from ``teacher``: a callable on the full state ``(B, N)`` -> amplitudes, or an
    object with such an ``act`` method (an :class:`~ks_torchrl.agents.mpc.MPC`), whose ``reset()``
    is called at the start of each round.

    ``buffer``: a TorchRL replay buffer of labelled pairs (``"observation"``, ``"action"``: the
    teacher's label, ``"distance"``, and with ``store_state`` the full ``"state"``); a
    ``LazyTensorStorage`` of ``max_size`` rows by default, sampled in batches of ``batch_size``.
    ``weight_decay``: Adam's (AdamW). A start whose state is no longer finite or whose distance
    exceeds ``divergence_threshold`` (the env's episode end) is no longer labelled.

    ``state_head`` (a :class:`~ks_torchrl.agents.networks.StateHead` on the student, with
    ``store_state``) adds ``state_weight`` times its mean squared error on the stored state's
    deviation from ``state_center`` (the target) to the regression loss; the optimiser trains it
    with the student.

    Examples:
        >>> import torch
        >>> from ks_torchrl.envs import KuramotoSivashinskyEnv
        >>> plant = KuramotoSivashinskyEnv(target="E2").plant
        >>> student = torch.nn.Sequential(torch.nn.Linear(8, 4), torch.nn.Tanh())
        >>> teacher = lambda v: torch.zeros(v.shape[0], 4, dtype=v.dtype)
        >>> dagger = DAgger(plant, student, teacher, frames=2, batch_size=8)
        >>> stats = dagger.collect(plant.target.expand(3, -1) + 0.1, steps=4, beta=1.0)
        >>> len(dagger.buffer), stats["teacher_share"]
        (12, 1.0)
        >>> dagger.fit(5)["updates"]
        5
    """

    def __init__(self, plant: Plant, policy: torch.nn.Module, teacher, frames: int = 1, buffer=None,
                 max_size: int = 200_000, batch_size: int = 256, lr: float = 1e-3, weight_decay: float = 0.0,
                 grad_clip: float = 1.0, seed: int = 0, store_state: bool = True,
                 divergence_threshold: float = float("inf"), state_head: torch.nn.Module | None = None,
                 state_weight: float = 0.0, state_center: torch.Tensor | None = None):
        if not (isinstance(batch_size, int) and batch_size > 0):
            raise ValueError(f"DAgger: batch_size={batch_size!r} must be a positive integer")
        if not lr > 0:
            raise ValueError(f"DAgger: lr={lr!r} must be positive")
        if not (isinstance(frames, int) and frames >= 1):
            raise ValueError(f"DAgger: frames={frames!r} must be a positive integer")
        if state_head is not None and not store_state:
            raise ValueError("DAgger: a state_head needs store_state=True (the stored states are its labels)")
        if state_head is not None and state_head.actor_net[0] is not policy:
            raise ValueError("DAgger: the state_head must be a StateHead on the student policy (its shared layers)")
        self.plant, self.policy, self.teacher, self.frames = plant, policy, teacher, max(1, int(frames))
        self.state_head, self.state_weight = state_head, float(state_weight)
        self.state_center = (torch.zeros(plant.grid_size) if state_center is None else
                             torch.as_tensor(state_center)).float()
        self.buffer = buffer if buffer is not None else TensorDictReplayBuffer(
            storage=LazyTensorStorage(max_size), batch_size=batch_size)
        params = list(policy.parameters()) + ([] if state_head is None else list(state_head.parameters()))
        self.optimizer = torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay)
        self.grad_clip, self.store_state = float(grad_clip), bool(store_state)
        self.divergence_threshold = float(divergence_threshold)
        self.generator = torch.Generator().manual_seed(seed)
        self.updates = self.rounds = 0

    @torch.no_grad()
    def collect(self, starts: torch.Tensor, steps: int, beta: float) -> dict:
        """One round from ``starts`` ``(B, N)``: ``steps`` control steps under the mixture with
        teacher share ``beta``; the labelled pairs join the buffer. Returns the round's figures:
        pairs added, the share of teacher actions applied, the student's error on the new labels
        before any fit on them (``r2_before``: the DAgger test error), and the final distances."""
        if not 0 <= beta <= 1:
            raise ValueError(f"DAgger: beta={beta!r} must be in [0, 1]")
        if not (isinstance(steps, int) and steps >= 1):
            raise ValueError(f"DAgger: steps={steps!r} must be a positive integer")
        plant = self.plant
        if hasattr(self.teacher, "reset"):
            self.teacher.reset()
        act = getattr(self.teacher, "act", self.teacher)
        v = starts.to(plant.device, plant.dtype)
        history = [plant.observe(v).float()] * self.frames
        obs, states, labels, students, dist, alive, applied_teacher = [], [], [], [], [], [], 0
        ok = torch.ones(v.shape[0], dtype=torch.bool, device=v.device)
        for _ in range(steps):
            o = torch.cat(history[-self.frames:], dim=-1)
            d = plant.distance(v)[..., 0]
            ok = ok & torch.isfinite(v).all(-1) & (d <= self.divergence_threshold)   # once diverged, never labelled
            label = act(v).float().clamp(-plant.action_bound, plant.action_bound)
            student = self.policy(o).float().clamp(-plant.action_bound, plant.action_bound)
            use_teacher = (torch.rand(v.shape[0], 1, generator=self.generator) < beta).to(v.device)
            a = torch.where(use_teacher, label, student)
            applied_teacher += int(use_teacher.sum())
            obs.append(o)
            labels.append(label)
            students.append(student)
            dist.append(d.float())
            alive.append(ok)
            if self.store_state:
                states.append(v.float())
            v = plant.step(v, a)
            history.append(plant.observe(v).float())
        label, student = torch.stack(labels, 1), torch.stack(students, 1)
        keep = (torch.stack(alive, 1) & torch.isfinite(label).all(-1)
                & torch.stack([torch.isfinite(o).all(-1) for o in obs], 1))
        td = TensorDict(observation=torch.stack(obs, 1), action=label, distance=torch.stack(dist, 1),
                        batch_size=[v.shape[0], steps])
        if self.store_state:
            td["state"] = torch.stack(states, 1)
        td = td[keep]
        self.buffer.extend(td)   # only finite rows: a blown-up state never enters the buffer
        self.rounds += 1
        final = plant.distance(v)[..., 0]
        return {"pairs": int(keep.sum()), "buffer": len(self.buffer), "diverged": int((~ok).sum()),
                "teacher_share": applied_teacher / (steps * v.shape[0]),
                "r2_before": r2_score(student[keep], label[keep]), "final_distance": final.float().tolist()}

    def loss(self, batch) -> torch.Tensor:
        if self.state_head is None or self.state_weight <= 0:
            return (self.policy(batch["observation"]) - batch["action"]).pow(2).sum(-1).mean()
        action, state = self.state_head.with_action(batch["observation"])   # the shared layers run once
        deviation = batch["state"] - self.state_center.to(batch["state"])
        return ((action - batch["action"]).pow(2).sum(-1).mean()
                + self.state_weight * (state - deviation).pow(2).mean())

    def fit(self, updates: int) -> dict:
        """``updates`` AdamW steps of the student on batches sampled from the buffer; a non-finite
        loss stops the fit before it reaches the weights (``FloatingPointError``)."""
        if len(self.buffer) == 0:
            raise RuntimeError("DAgger.fit: the buffer is empty; collect a round first")
        if not (isinstance(updates, int) and updates >= 1):
            raise ValueError(f"DAgger.fit: updates={updates!r} must be a positive integer")
        losses = []
        for _ in range(updates):
            loss = self.loss(self.buffer.sample())
            if not torch.isfinite(loss):
                raise FloatingPointError(f"DAgger.fit: non-finite regression loss at update {self.updates}; "
                                         "the student's weights were not changed by it")
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_([p for group in self.optimizer.param_groups for p in group["params"]],
                                           self.grad_clip)
            self.optimizer.step()
            losses.append(float(loss.detach()))
            self.updates += 1
        return {"updates": updates, "loss": sum(losses[-50:]) / max(1, len(losses[-50:]))}

    def pairs(self):
        """Every labelled pair gathered, as stored (read from the storage: indexing the buffer
        would apply its sampling transforms, e.g. a reflection)."""
        return self.buffer.storage[: len(self.buffer)]

    @torch.no_grad()
    def r2(self, data=None) -> float:
        """The student's :func:`r2_score` on ``data`` (all the pairs gathered by default)."""
        data = self.pairs() if data is None else data
        return r2_score(self.policy(data["observation"]), data["action"])

    @torch.no_grad()
    def state_r2(self, data=None) -> float:
        """The state head's :func:`r2_score` for the state's deviation from the target (NaN without a head)."""
        if self.state_head is None:
            return float("nan")
        data = self.pairs() if data is None else data
        return r2_score(self.state_head(data["observation"]), data["state"] - self.state_center.to(data["state"]))


class PolicyTeacher:
    """A full-state actor as the DAgger teacher: ``act(v)`` is ``actor(v)`` on the true state
    ``v`` ``(B, N)``, without gradient. A learned actor is a smooth function of the state, so its
    labels agree across the states a student visits (a receding-horizon plan's need not).
    ``stats`` has the :class:`~ks_torchrl.agents.mpc.MPC`'s keys, so a round records the same figures.

    Examples:
        >>> import torch
        >>> teacher = PolicyTeacher(torch.nn.Linear(64, 4))
        >>> teacher.act(torch.zeros(3, 64, dtype=torch.float64)).shape, teacher.stats["steps"]
        (torch.Size([3, 4]), 1)
    """

    def __init__(self, actor: torch.nn.Module):
        self.actor = actor
        self.stats = {"steps": 0, "seconds": 0.0, "skipped": 0}

    def reset(self) -> None:
        """Nothing to reset: the actor has no plan or memory."""

    @torch.no_grad()
    def act(self, v: torch.Tensor) -> torch.Tensor:
        t0 = time.perf_counter()
        a = self.actor(v.float())
        self.stats["steps"] += 1
        self.stats["seconds"] += time.perf_counter() - t0
        return a


def r2_score(prediction: torch.Tensor, label: torch.Tensor) -> float:
    """Coefficient of determination of ``prediction`` for ``label`` (rows), over all components:
    ``1 - sum |p - y|^2 / sum |y - mean y|^2``."""
    if label.numel() == 0:
        return float("nan")
    label = label.reshape(-1, label.shape[-1]).double()
    prediction = prediction.reshape(label.shape).double()
    residual = (prediction - label).pow(2).sum()
    total = (label - label.mean(0)).pow(2).sum()
    return float(1 - residual / total) if total > 0 else float("nan")


__all__ = ["DAgger", "PolicyTeacher", "r2_score"]
