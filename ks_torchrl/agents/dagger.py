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

    def start_round(self, starts: torch.Tensor, steps: int, beta: float):
        """A round's checks and start: ``(the teacher's act, the states, the frame history)``, the
        teacher reset and the history padded with the first reading (as ``CatFrames`` pads it)."""
        if not 0 <= beta <= 1:
            raise ValueError(f"DAgger: beta={beta!r} must be in [0, 1]")
        if not (isinstance(steps, int) and steps >= 1):
            raise ValueError(f"DAgger: steps={steps!r} must be a positive integer")
        if hasattr(self.teacher, "reset"):
            self.teacher.reset()
        v = starts.to(self.plant.device, self.plant.dtype)
        return getattr(self.teacher, "act", self.teacher), v, [self.plant.observe(v).float()] * self.frames

    #: a recurrent student carries its memory along the round (:class:`SequenceDAgger`)
    recurrent = False

    @torch.no_grad()
    def rollout(self, starts: torch.Tensor, steps: int, beta: float):
        """A round's closed loops under the mixture: ``(rows, final states, teacher steps applied,
        still labelled)``, ``rows`` the per-step ``"observation"`` (the student's input),
        ``"action"`` (the teacher's label), ``"student"``, ``"distance"``, ``"alive"`` (not diverged;
        for a recurrent student also every input and label finite so far) and ``"state"``, stacked
        ``(B, steps, ...)``."""
        plant = self.plant
        act, v, history = self.start_round(starts, steps, beta)
        memory = self.policy.initial_memory(v.shape[0], v.device) if self.recurrent else None
        rows = {k: [] for k in ("observation", "action", "student", "distance", "alive", "state")}
        ok, applied_teacher = torch.ones(v.shape[0], dtype=torch.bool, device=v.device), 0
        for _ in range(steps):
            o = torch.cat(history[-self.frames:], dim=-1)
            d = plant.distance(v)[..., 0]
            ok = ok & torch.isfinite(v.flatten(1)).all(-1) & (d <= self.divergence_threshold)   # once diverged, never labelled
            label = act(v).float().clamp(-plant.action_bound, plant.action_bound)
            if self.recurrent:   # a row once unlabelled stays so: its memory is past use
                ok = ok & torch.isfinite(o).all(-1) & torch.isfinite(label).all(-1)
                student, memory = self.policy.step(torch.where(ok[:, None], o, 0.0), memory)
            else:
                student = self.policy(o)
            student = student.float().clamp(-plant.action_bound, plant.action_bound)
            use_teacher = (torch.rand(v.shape[0], 1, generator=self.generator) < beta).to(v.device)
            applied_teacher += int(use_teacher.sum())
            for key, value in zip(rows, (o, label, student, d.float(), ok, v.float() if self.store_state else None)):
                if value is not None:
                    rows[key].append(value)
            v = plant.step(v, torch.where(use_teacher, label, student))
            history.append(plant.observe(v).float())
        return {k: torch.stack(x, 1) for k, x in rows.items() if x}, v, applied_teacher, ok

    def collect(self, starts: torch.Tensor, steps: int, beta: float) -> dict:
        """One round from ``starts`` ``(B, N)``: ``steps`` control steps under the mixture with
        teacher share ``beta``; the labelled pairs join the buffer. Returns the round's figures:
        pairs added, the share of teacher actions applied, the student's error on the new labels
        before any fit on them (``r2_before``: the DAgger test error), and the final distances."""
        rows, v, applied_teacher, ok = self.rollout(starts, steps, beta)
        label, student = rows["action"], rows.pop("student")
        keep = rows.pop("alive") & torch.isfinite(label).all(-1) & torch.isfinite(rows["observation"]).all(-1)
        td = TensorDict(rows, batch_size=[v.shape[0], steps])[keep]
        self.buffer.extend(td)   # only finite rows: a blown-up state never enters the buffer
        return self.end_round(int(keep.sum()), steps, v, applied_teacher, ok, r2_score(student[keep], label[keep]))

    def end_round(self, pairs: int, steps: int, v: torch.Tensor, applied_teacher: int, ok: torch.Tensor,
                  r2_before: float) -> dict:
        """A round's figures (``v`` its final states, ``ok`` its starts still labelled), the round counted."""
        self.rounds += 1
        return {"pairs": pairs, "buffer": self.labelled, "diverged": int((~ok).sum()),
                "teacher_share": applied_teacher / (steps * v.shape[0]),
                "r2_before": r2_before, "final_distance": self.plant.distance(v)[..., 0].float().tolist()}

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

    def label_pairs(self) -> TensorDict:
        """The labelled pairs (the labels file's rows): :meth:`pairs`."""
        return self.pairs()

    @property
    def labelled(self) -> int:
        """How many labelled pairs the buffer holds."""
        return len(self.buffer)

    #: the pairs a round's scores read: every ``k``-th stored row, at most this many labelled pairs
    #: (measured: both scores over all 614,400 pairs of E1's last round took a third as long as its fit)
    score_pairs = 65536

    def scored(self):
        """The rows :meth:`r2` and :meth:`state_r2` read by default: every ``k``-th stored row, ``k``
        the smallest stride that keeps at most :attr:`score_pairs` pairs (all of them while they fit)."""
        data = self.pairs()
        per_row = max(1, self.labelled // max(1, len(data)))
        stride = max(1, -(-len(data) * per_row // self.score_pairs))
        return data[::stride]

    @torch.no_grad()
    def r2(self, data=None) -> float:
        """The student's :func:`r2_score` on ``data`` (by default :meth:`scored`: the pairs gathered,
        strided to at most :attr:`score_pairs`)."""
        data = self.scored() if data is None else data
        return r2_score(self.policy(data["observation"]), data["action"])

    @torch.no_grad()
    def state_r2(self, data=None) -> float:
        """The state head's :func:`r2_score` for the state's deviation from the target (NaN without a
        head), on ``data`` (by default :meth:`scored`)."""
        if self.state_head is None:
            return float("nan")
        data = self.scored() if data is None else data
        return r2_score(self.state_head(data["observation"]), data["state"] - self.state_center.to(data["state"]))


class SequenceDAgger(DAgger):
    r"""DAgger with a recurrent student: a :class:`~ks_torchrl.agents.networks.MemoryActor`
    carries its memory along each round's closed loops (from zero at the start, through the
    teacher's steps too), and the buffer stores whole trajectories, not pairs: a row is one start's
    ``steps`` windows, labels and states (``(steps, ...)``) with ``"mask"`` ``(steps,)`` marking
    the labelled steps (after a divergence: zeros, unlabelled). The regression runs the memory over
    each sampled trajectory from zero, as in the env (backpropagation through the whole episode,
    so no burn-in and no stored memory), and averages the error over the labelled steps. A
    mirrored row (``ReflectionAugmentation`` as the buffer's transform) is a whole trajectory mirrored.

    ``batch_size``: trajectories per update; ``pairs_per_update``: of their labelled steps, how many
    the regression draws (the memory runs over every trajectory, the head over the steps drawn:
    many trajectories a batch for the memory at about a feed-forward student's cost). ``state_head``: a
    :class:`~ks_torchrl.agents.networks.StateHead` on the actor's head (:attr:`MemoryActor.head`),
    so that the memory learns to carry the state. Written here because TorchRL has no imitation
    trainer, and its ``SliceSampler`` slices of one buffer of steps would start from a stored or zero
    memory mid-episode; a row per trajectory starts every sequence where the env does.

    Examples:
        >>> import torch
        >>> from ks_torchrl.envs import KuramotoSivashinskyEnv
        >>> from ks_torchrl.agents.networks import MemoryActor
        >>> plant = KuramotoSivashinskyEnv(target="E2").plant
        >>> o_T = plant.observe(plant.target).float().repeat(2)
        >>> student = MemoryActor(8, 4, memory_size=4, hidden=(8, 8), center=o_T)
        >>> teacher = lambda v: torch.zeros(v.shape[0], 4, dtype=v.dtype)
        >>> dagger = SequenceDAgger(plant, student, teacher, frames=2, batch_size=2)
        >>> stats = dagger.collect(plant.target.expand(3, -1) + 0.1, steps=4, beta=0.5)
        >>> len(dagger.buffer), dagger.pairs()["observation"].shape, stats["pairs"]
        (3, torch.Size([3, 4, 8]), 12)
        >>> dagger.fit(2)["updates"]
        2
    """

    def __init__(self, plant: Plant, policy: torch.nn.Module, teacher, frames: int = 1, buffer=None,
                 max_size: int = 5_000, batch_size: int = 32, pairs_per_update: int | None = 512,
                 state_head: torch.nn.Module | None = None, **kw):
        if not all(hasattr(policy, m) for m in ("step", "head", "initial_memory")):
            raise ValueError(f"SequenceDAgger: the student must be a MemoryActor, not {type(policy).__name__}")
        if state_head is not None and state_head.actor_net[0] is not policy.head:
            raise ValueError("SequenceDAgger: the state_head must be a StateHead on the student's head")
        super().__init__(plant, policy, teacher, frames, buffer, max_size, batch_size, state_head=None, **kw)
        if pairs_per_update is not None and not (isinstance(pairs_per_update, int) and pairs_per_update > 0):
            raise ValueError(f"SequenceDAgger: pairs_per_update={pairs_per_update!r} must be a positive integer or None")
        self.pairs_per_update = pairs_per_update
        self.state_head = state_head   # set after DAgger's check, which is for a feed-forward student
        if state_head is not None:   # its own weights (the layers it reads are the student's)
            self.optimizer.add_param_group({"params": list(state_head.parameters())})

    recurrent = True

    def collect(self, starts: torch.Tensor, steps: int, beta: float) -> dict:
        rows, v, applied_teacher, ok = self.rollout(starts, steps, beta)
        label, student, keep = rows["action"], rows.pop("student"), rows.pop("alive")
        clean = lambda x: torch.where(keep.reshape(*keep.shape, *[1] * (x.ndim - 2)), x, 0.0)   # no NaN stored
        td = TensorDict({k: clean(x) for k, x in rows.items()}, batch_size=[v.shape[0]])
        td["mask"] = keep
        self.buffer.extend(td[keep[:, 0]])   # a start unlabelled from its first step is left out
        r2_before = r2_score(student[keep], label[keep])
        return self.end_round(int(keep[keep[:, 0]].sum()), steps, v, applied_teacher, ok, r2_before)

    def features(self, observation: torch.Tensor) -> torch.Tensor:
        """The head's input along whole trajectories ``(B, T, n_obs)`` (:meth:`MemoryActor.sequence_features`)."""
        return self.policy.sequence_features(observation)

    def outputs(self, features: torch.Tensor):
        """``(action, state deviation or None)`` from the head's input, one pass of the shared layers."""
        if self.state_head is None:
            return self.policy.head(features), None
        return self.state_head.with_action(features)

    def loss(self, batch) -> torch.Tensor:
        """The regression over ``pairs_per_update`` labelled steps drawn from the batch's trajectories
        (all of them with ``None``): the memory runs over every trajectory, the head (the cost of a
        wide head) over the steps drawn."""
        mask = batch["mask"]
        rows = self.features(batch["observation"])[mask]
        picked = {k: batch[k][mask] for k in ("action", "state") if k in batch.keys()}
        if self.pairs_per_update is not None and rows.shape[0] > self.pairs_per_update:
            pick = torch.randint(0, rows.shape[0], (self.pairs_per_update,), generator=self.generator)
            rows, picked = rows[pick], {k: v[pick] for k, v in picked.items()}
        action, state = self.outputs(rows)
        loss = (action - picked["action"]).pow(2).sum(-1).mean()
        if state is not None and self.state_weight > 0:
            loss = loss + self.state_weight * (state - (picked["state"] - self.state_center.to(state))).pow(2).mean()
        return loss

    @property
    def labelled(self) -> int:
        return int(self.pairs()["mask"].sum()) if len(self.buffer) else 0

    @staticmethod
    def steps(data) -> TensorDict:
        """Trajectories ``[S]`` as their steps ``[S, T]``."""
        keys = [k for k in data.keys() if data[k].ndim >= 2]   # not the buffer's "index" of each row
        return TensorDict({k: data[k] for k in keys}, batch_size=data["mask"].shape)

    def label_pairs(self) -> TensorDict:
        """The labelled steps of every stored trajectory as pairs (the labels file's rows)."""
        data = self.steps(self.pairs())
        return data.exclude("mask")[data["mask"]]

    @torch.no_grad()
    def _over_pairs(self, which: int, data=None, chunk: int = 256):
        data = self.scored() if data is None else data
        out = [self.outputs(self.features(data["observation"][i:i + chunk]))[which] for i in range(0, len(data), chunk)]
        return torch.cat(out)[data["mask"]], self.steps(data)[data["mask"]]

    def r2(self, data=None) -> float:
        prediction, rows = self._over_pairs(0, data)
        return r2_score(prediction, rows["action"])

    def state_r2(self, data=None) -> float:
        if self.state_head is None:
            return float("nan")
        prediction, rows = self._over_pairs(1, data)
        return r2_score(prediction, rows["state"] - self.state_center.to(rows["state"]))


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


__all__ = ["DAgger", "PolicyTeacher", "SequenceDAgger", "r2_score"]
