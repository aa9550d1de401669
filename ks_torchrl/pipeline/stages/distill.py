"""The ``distill`` stage: the recipe's sensor actor distilled from a full-state teacher by DAgger
(:class:`~ks_torchrl.agents.dagger.DAgger`), read top to bottom. It uses the model: the teacher
reads the simulated true state.

The teacher (``distill.teacher``) is a full-state policy (``network.actor_key=state``): by default
(``stage``) the actor that the run's own teacher stage trained just before
(``stages: [teacher, distill, apg]``, :mod:`ks_torchrl.pipeline.stages.teacher`); or a policy file
or shipped name (``seeds/E1_state_0``), which drops the teacher stage; or, as an option, the
full-state MPC (``mpc``: receding-horizon plans through the solver and its gradient, one plan per
visited state).

env (its plant; starts of the training bank) -> actor -> teacher -> labels
(``distill.labels``: a labels file or a shipped target's labels, fitted first) -> rounds (collect
under the teacher/student mixture, label, aggregate, fit, validate, write the labels and the
checkpoint) -> the final policy. ``stages: [distill, apg]`` then fine-tunes the distilled actor.
A recurrent actor (``network.memory``) is fitted along whole trajectories
(:class:`~ks_torchrl.agents.dagger.SequenceDAgger`), a feed-forward one on pairs (:class:`~ks_torchrl.agents.dagger.DAgger`).

With the MPC the labelling is the cost (one MPC step per visited state); ``ks-torchrl train recipe=<T>_teacher``
runs the rounds and writes ``labels.pt`` into its run folder, and with the shipped
``ks_torchrl/data/labels/<T>.pt`` (E1, E3) ``stages=[distill] distill.labels=<T> distill.rounds=0``
fits them in seconds. The policy files of a distillation hold the recipe's critic untrained (only
the actor is distilled).
"""
from __future__ import annotations

import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from ...agents.dagger import DAgger, PolicyTeacher, SequenceDAgger
from ...agents.linear import LinearModel, LQRPolicy
from ...agents.ddpg import make_actor_critic
from ...agents.networks import AgentsPolicy, MemoryActor, StateHead
from ...agents.mpc import MPC
from ...envs.make import TRAIN_BANK_SEED, initial_bank, local_policy, make_env
from ...transforms import ActuatorAgents, ReflectionAugmentation
from ..checkpoint import TRAINING_FORMAT, VERSION
from ..evaluate import load_policy
from ..labels import LABEL_KEYS, load_labels, save_labels
from ..schema import TEACHER_FROM_STAGE, RecipeError
from .base import Policy, StageBase


def _finite(x: float):
    """``x``, or ``None`` where it is not finite (JSON has no NaN)."""
    return x if x == x and abs(x) != float("inf") else None


class DistillStage(StageBase):
    """The DAgger rounds of ``distill.*`` on the recipe's plant and actor; same validation, policy
    files and evaluation as the other stages. A first stage: it trains from scratch. Its state (actor, optimizer, round, the labels
    gathered) is written to ``checkpoints/distill.pt`` after the fit of given labels and after each
    round; a stop (SIGTERM, SIGINT) is honoured after the round in progress.

    Examples:
        >>> import tempfile
        >>> from ks_torchrl.pipeline.config import load_config
        >>> cfg = load_config("smoke", ["stages=[distill]", "distill.rounds=1", "distill.starts=2",
        ...     "distill.steps=2", "distill.fit_updates=3", "distill.mpc_horizon=0.5", "distill.mpc_first_iters=2",
        ...     "distill.mpc_iters=1", "logger.backend=none"])
        >>> stats = DistillStage(cfg, tempfile.mkdtemp(), log=lambda *a: None).train()
        >>> stats["rounds"], stats["pairs"]
        (1, 4)
    """

    name = "distill"

    def __init__(self, cfg: DictConfig, run, log=print, stop=None, policy: Policy | None = None):
        super().__init__(cfg, run, log, stop)
        d = cfg.distill
        bank = initial_bank(cfg, TRAIN_BANK_SEED)
        self.env = make_env(cfg, batch=d.starts, initial=bank)   # attractor starts of the training bank
        self.actor, self.critic = make_actor_critic(cfg, self.env)
        taught = policy is not None and policy.role == "teacher"   # the teacher stage's actor: imitated, not a start
        self.start_from(None if taught else policy)
        self.plant = self.env.base_env.plant
        self.teacher = self.make_teacher(policy.source if taught else None)
        # a recurrent student (network.memory) is fitted along whole trajectories (SequenceDAgger)
        recurrent = isinstance(self.actor, MemoryActor)
        net = self.actor.head if recurrent else self.actor.module
        # a local student: its shared net over each actuator's window (the env's ActuatorAgents)
        student = (AgentsPolicy.of(next(t for t in self.env.transform if isinstance(t, ActuatorAgents)), net)
                   if local_policy(cfg) else self.actor if recurrent else net)
        # an auxiliary state head (distill.state_head) learns from the visited states, which are then stored
        self.state_head = StateHead(net, self.plant.grid_size).to(cfg.env.device) if d.state_head > 0 else None
        stored = ("state",) if self.state_head is not None else ()
        self.reflection = ReflectionAugmentation(d.reflect, state_keys=stored, seed=cfg.seed) if d.reflect > 0 else None
        # a row: a labelled pair, or for a recurrent student a trajectory of distill.steps pairs (a batch:
        # distill.trajectories of them, the memory run over each, distill.batch of their steps regressed)
        rows, batch = (-(-d.max_pairs // d.steps), d.trajectories) if recurrent else (d.max_pairs, d.batch)
        buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(rows, device=cfg.env.device), batch_size=batch,
                                        transform=self.reflection)
        learner, more = (SequenceDAgger, {"pairs_per_update": d.batch}) if recurrent else (DAgger, {})
        self.dagger = learner(self.plant, student, self.teacher,
                              frames=cfg.env.frame_stack, buffer=buffer, batch_size=batch, lr=d.lr, **more,
                              weight_decay=d.weight_decay, seed=cfg.seed,
                              store_state=bool(stored),   # labels files hold the student's inputs, not the states
                              divergence_threshold=cfg.env.divergence_threshold, state_head=self.state_head,
                              state_weight=d.state_head, state_center=self.plant.target)
        n_obs, n_act = self.env.observation_spec["observation"].shape[-1], self.plant.n_actuators
        if d.labels and not self.checkpoint.is_file():   # a resumed run takes its pairs from the checkpoint
            given = load_labels(d.labels, n_obs, n_act, cfg.env.target)
            if len(given) + d.rounds * d.starts * d.steps > d.max_pairs:
                raise RecipeError(f"distill.max_pairs={d.max_pairs} is below the {len(given)} given pairs and the "
                                  f"{d.rounds * d.starts * d.steps} of the rounds")
            self.dagger.buffer.extend(given.to(cfg.env.device))
        self.round, self.history = 0, []

    def make_teacher(self, source=None):
        """The teacher: the full-state actor of the run's teacher stage (``distill.teacher=stage``:
        the policy file ``source`` it handed on, or ``<run>/teacher/policy.pt`` on a resume), of the
        policy file or shipped name ``distill.teacher`` (trained on the same system and target, with
        ``network.actor_key=state``), the MPC on the plant (``distill.teacher=mpc``), or LQR at the
        target on the plant's linearisation (``distill.teacher=lqr``, action weight
        ``distill.lqr_action_weight``), or the local proportional law on the sensors
        (``distill.teacher=proportional``, gain ``distill.proportional_gain``; the one teacher that
        does not read the state)."""
        cfg, d = self.cfg, self.cfg.distill
        if d.teacher == "lqr":   # LQR at the target on the stage's plant (agents/linear.py): full state, the model
            lqr = LQRPolicy(LinearModel.from_env(self.env), d.lqr_action_weight)
            return PolicyTeacher(lambda v: lqr(TensorDict({"state": v}, batch_size=v.shape[:1]))["action"])
        if d.teacher == "proportional":   # the local law a_i = -k (y_i - y_i*): the sensors only (model-free)
            plant, gain = self.plant, d.proportional_gain
            setpoint = plant.observe(plant.target[None])[0]
            return PolicyTeacher(lambda v: -gain * (plant.observe(v.to(plant.dtype)) - setpoint))
        if d.teacher == "mpc":
            return MPC(self.plant, horizon=d.mpc_horizon, iters=d.mpc_iters, first_iters=d.mpc_first_iters,
                       lr=d.mpc_lr, objective=d.mpc_objective, success_distance=cfg.eval.success_distance,
                       tau=d.mpc_tau)
        if d.teacher == TEACHER_FROM_STAGE:
            source = source or self.run.teacher_path / "policy.pt"
            if not Path(source).is_file():
                raise RecipeError(f"distill.teacher={d.teacher}: the teacher stage's policy {source} is missing; "
                                  f"the teacher stage of this run has not ended")
        source = source or d.teacher
        tcfg, actor, _ = load_policy(source)
        for what, theirs, ours in (("network.actor_key", tcfg.network.actor_key, "state"),
                                   ("env.system", tcfg.env.system, cfg.env.system),
                                   ("env.target", tcfg.env.target, cfg.env.target),
                                   ("env.L", tcfg.env.L, cfg.env.L),
                                   ("env.n_actuators", tcfg.env.n_actuators, cfg.env.n_actuators),
                                   ("env.actuator_normalisation", tcfg.env.actuator_normalisation,
                                    cfg.env.actuator_normalisation)):
            if theirs != ours:
                raise RecipeError(f"distill.teacher={str(source)!r} has {what}={theirs!r}; this recipe needs {ours!r}")
        return PolicyTeacher(actor.module.to(cfg.env.device))

    def counters(self) -> tuple[int, int]:
        return 0, self.dagger.updates

    # -- checkpoints -----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        data = self.dagger.pairs()
        keys = LABEL_KEYS + (("state",) if self.state_head is not None else ()) + (("mask",) if "mask" in data.keys() else ())
        return {"format": TRAINING_FORMAT, "version": VERSION, "stage": "distill", "commit": self.run.commit,
                "config": OmegaConf.to_container(self.cfg), "round": self.round, "validations": self.validations,
                "updates": self.dagger.updates, "history": self.history, "actor": self.actor.state_dict(),
                "critic": self.critic.state_dict(), "optimizer": self.dagger.optimizer.state_dict(),
                "labels": {k: data[k].clone() for k in keys}, "torch_rng": torch.get_rng_state(),
                "state_head": None if self.state_head is None else self.state_head.state_dict(),
                "env_rng": self.env.base_env.rng.get_state(), "mix_rng": self.dagger.generator.get_state(),
                "reflect_rng": None if self.reflection is None else self.reflection.generator.get_state(),
                "best_score": self.run.best_score}

    def load_state_dict(self, ckpt: dict) -> None:
        parts = {"actor": self.actor, "critic": self.critic, "optimizer": self.dagger.optimizer}
        if self.state_head is not None:
            parts["state_head"] = self.state_head
        self.load_parts(ckpt, parts)
        self.dagger.buffer.empty()
        labels = ckpt["labels"]
        self.dagger.buffer.extend(TensorDict(labels, batch_size=[labels["action"].shape[0]]))
        torch.set_rng_state(ckpt["torch_rng"])
        self.env.base_env.rng.set_state(ckpt["env_rng"])
        self.dagger.generator.set_state(ckpt["mix_rng"])
        if self.reflection is not None and ckpt.get("reflect_rng") is not None:
            self.reflection.generator.set_state(ckpt["reflect_rng"])
        self.round, self.validations, self.history = ckpt["round"], ckpt["validations"], ckpt["history"]
        self.dagger.updates, self.run.best_score = ckpt["updates"], ckpt["best_score"]

    # -- the rounds --------------------------------------------------------------------------------
    def beta(self, r: int) -> float:
        """Teacher share of round ``r``: ``distill.beta ** r`` (1 in round 0); with labels given (their
        round 0 is behind them) ``distill.beta ** (r + 1)``."""
        d = self.cfg.distill
        return d.beta ** (r + 1 if d.labels else r)

    def train(self) -> dict:
        d = self.cfg.distill
        t0 = time.perf_counter()
        if len(self.dagger.buffer) and self.round == 0 and self.dagger.updates == 0:   # the given labels first
            fit = self.dagger.fit(d.fit_updates)
            self.log(f"distill: fitted {len(self.dagger.buffer)} given labels ({d.labels}): loss {fit['loss']:.4g}, "
                     f"R2 {self.dagger.r2():.3f}, {time.perf_counter() - t0:.0f} s")
            if d.rounds == 0:
                self.log(f"distill: validation {self.validate()}")
            self.save_checkpoint()
        while self.round < d.rounds:
            r, t_round = self.round, time.perf_counter()
            base = self.env.base_env
            starts = base.initial.sample(d.starts, base.rng).to(base.device, self.plant.dtype)
            stats = self.dagger.collect(starts.reshape(-1, *self.plant.state_shape), d.steps, self.beta(r))
            t_fit = time.perf_counter()
            fit = self.dagger.fit(d.fit_updates)
            t_fitted = time.perf_counter()
            self.round += 1
            final = torch.tensor(stats["final_distance"])
            entry = {"round": r, "beta": self.beta(r), "teacher_share": stats["teacher_share"], "pairs": stats["pairs"],
                     "buffer": stats["buffer"], "diverged": stats["diverged"], "r2_before": _finite(stats["r2_before"]),
                     "r2_after": _finite(self.dagger.r2()), "loss": fit["loss"], "teacher_skipped": self.teacher.stats["skipped"],
                     "reached": int((final < self.cfg.eval.success_distance).sum()),
                     "teacher_s": self.teacher.stats["seconds"], "collect_s": t_fit - t_round,
                     "fit_s": t_fitted - t_fit}
            if self.state_head is not None:   # what the head knows of the state, on all the pairs
                entry["state_r2"] = _finite(self.dagger.state_r2())
            t_validate = time.perf_counter()
            entry.update(self.validate())
            entry.update(validate_s=time.perf_counter() - t_validate, wall_s=time.perf_counter() - t_round)
            self.history.append(entry)
            save_labels(self.run.path / "labels.pt", self.dagger.label_pairs(), self.cfg, self.run.commit)
            self.save_checkpoint()
            self.log("distill round " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                                  for k, v in entry.items()))
            if self.stop_requested and self.round < d.rounds:
                raise self.stopped(f" after distillation round {self.round}/{d.rounds}", self.checkpoint)
        self.save_policy()
        self.save_checkpoint()
        return self.summary(time.perf_counter() - t0)

    def describe(self, stats: dict) -> str:
        return (f"distilled in {stats['wall_s']:.0f} s: {stats['rounds']} rounds, {stats['pairs']} labelled pairs, "
                f"{stats['updates']} regression steps")

    def extra(self, stats: dict) -> dict:
        return {"distill_rounds": stats["history"], "distill_pairs": stats["pairs"], "distill_wall_s": stats["wall_s"]}

    def summary(self, wall_s: float = 0.0) -> dict:
        """What the distillation did so far, in the trainers' statistics keys."""
        return {"rounds": self.round, "pairs": self.dagger.labelled, "updates": self.dagger.updates, "frames": 0,
                "validations": self.validations, "wall_s": wall_s, "history": self.history}


__all__ = ["DistillStage"]
