"""``loss.algorithm=distill``: the recipe's sensor actor distilled from the full-state MPC by DAgger
(:class:`~ks_torchrl.agents.dagger.DAgger`), read top to bottom. It uses the model: the MPC
teacher plans with the solver, its gradients and the true state.

recipe -> run folder -> env (its plant; starts of the training bank) -> actor -> teacher (MPC)
-> labels (``distill.labels``: a labels file or a shipped target's labels, fitted first) ->
rounds (collect under the teacher/student mixture, label, aggregate, fit, validate, write the
labels and the checkpoint) -> the final policy. ``apg.finetune=true`` then fine-tunes the
distilled actor by APG (:func:`ks_torchrl.pipeline.train.train`).

The labelling is the cost (one MPC step per visited state); ``ks-torchrl train recipe=<T>_teacher``
runs the rounds and writes ``labels.pt`` into its run folder, and with the shipped
``ks_torchrl/data/labels/<T>.pt`` (E1, E3) ``loss.algorithm=distill distill.labels=<T>
distill.rounds=0`` fits them in seconds. The policy files of a distillation hold the recipe's
critic untrained (only the actor is distilled).
"""
from __future__ import annotations

import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from ..agents.dagger import DAgger
from ..agents.ddpg import make_actor_critic
from ..agents.mpc import MPC
from ..envs.make import TRAIN_BANK_SEED, make_env
from ..envs.systems import get_system
from ..transforms import ReflectionAugmentation
from .checkpoint import TRAINING_FORMAT, VERSION, CheckpointError, save_atomic
from .config import RecipeError, labels_file, load_config, shipped_labels  # noqa: F401  (load_config: the example)
from .faults import Interrupted, StopRequest
from .run import RunFolder, setup

LABELS_FORMAT = "ks_torchrl-labels"
DISTILL_CHECKPOINT = Path("checkpoints") / "distill.pt"
LABEL_KEYS = ("observation", "action", "distance")


def load_labels(source: str, n_obs: int, n_act: int, target: str | None = None) -> TensorDict:
    """The labelled pairs of a labels file (or of a shipped target's, ``"E1"``), checked against
    the actor's input and output sizes, the recipe's target, and for finite values; every problem
    is one :class:`~ks_torchrl.pipeline.config.RecipeError` line naming the value."""
    path = labels_file(source)
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:   # truncated, foreign, unpicklable: one line
        raise RecipeError(f"distill.labels={source!r}: {path} cannot be read ({type(err).__name__})") from None
    if not isinstance(data, dict) or data.get("format") != LABELS_FORMAT or any(k not in data for k in LABEL_KEYS):
        raise RecipeError(f"distill.labels={source!r}: {path} is not a labels file")
    if target is not None and data.get("target", target) != target:
        raise RecipeError(f"distill.labels={source!r}: labels of {data['target']}, the recipe's target is {target}")
    td = TensorDict({k: data[k] for k in LABEL_KEYS}, batch_size=[data["action"].shape[0]])
    if td["observation"].shape[-1] != n_obs or td["action"].shape[-1] != n_act:
        raise RecipeError(f"distill.labels={source!r}: pairs of {td['observation'].shape[-1]} inputs and "
                          f"{td['action'].shape[-1]} actions, the recipe's actor has {n_obs} and {n_act}")
    if not all(torch.isfinite(v).all() for v in td.values()):
        raise RecipeError(f"distill.labels={source!r}: {path} holds non-finite pairs")
    return td


def save_labels(path: Path, data: TensorDict, cfg: DictConfig, commit: str) -> Path:
    save_atomic({"format": LABELS_FORMAT, "version": VERSION, "commit": commit, "target": cfg.env.target,
                 "distill": OmegaConf.to_container(cfg.distill), **{k: data[k].clone() for k in LABEL_KEYS}}, path)
    return path


def _finite(x: float):
    """``x``, or ``None`` where it is not finite (JSON has no NaN)."""
    return x if x == x and abs(x) != float("inf") else None


class DistillTrainer:
    """The DAgger rounds of ``distill.*`` on the recipe's plant and actor; same validation, policy
    files and evaluation as the other trainers. Its state (actor, optimizer, round, the labels
    gathered) is written to ``checkpoints/distill.pt`` after the fit of given labels and after each
    round; a stop (SIGTERM, SIGINT) is honoured after the round in progress.

    Examples:
        >>> import tempfile
        >>> cfg = load_config("smoke", ["loss.algorithm=distill", "distill.rounds=1", "distill.starts=2",
        ...     "distill.steps=2", "distill.fit_updates=3", "distill.mpc_horizon=0.5", "distill.mpc_first_iters=2",
        ...     "distill.mpc_iters=1", "logger.backend=none"])
        >>> stats = DistillTrainer(cfg, tempfile.mkdtemp(), log=lambda *a: None).train()
        >>> stats["rounds"], stats["pairs"]
        (1, 4)
    """

    def __init__(self, cfg: DictConfig, run, log=print, stop: StopRequest | None = None):
        self.cfg, self.log, self.stop = cfg, log, stop
        self.run = run if isinstance(run, RunFolder) else RunFolder(run, cfg)
        setup(cfg)
        d = cfg.distill
        bank = get_system(cfg.env.system).initial_bank(TRAIN_BANK_SEED, cfg.env.scheme)
        self.env = make_env(cfg, batch=d.starts, initial=bank)   # attractor starts of the training bank
        self.actor, self.critic = make_actor_critic(cfg, self.env)
        self.plant = self.env.base_env.plant
        self.teacher = MPC(self.plant, horizon=d.mpc_horizon, iters=d.mpc_iters, first_iters=d.mpc_first_iters,
                           lr=d.mpc_lr, objective=d.mpc_objective, success_distance=cfg.eval.success_distance,
                           tau=cfg.apg.tau)
        self.reflection = ReflectionAugmentation(d.reflect, state_keys=(), seed=cfg.seed) if d.reflect > 0 else None
        buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(d.max_pairs, device=cfg.env.device), batch_size=d.batch,
                                        transform=self.reflection)
        self.dagger = DAgger(self.plant, self.actor.module, self.teacher, frames=cfg.env.frame_stack, buffer=buffer,
                             batch_size=d.batch, lr=d.lr, weight_decay=d.weight_decay, seed=cfg.seed,
                             store_state=False,   # labels files hold the student's inputs, not the states
                             divergence_threshold=cfg.env.divergence_threshold)
        n_obs, n_act = self.env.observation_spec["observation"].shape[-1], self.env.action_spec.shape[-1]
        if d.labels and not self.checkpoint.is_file():   # a resumed run takes its pairs from the checkpoint
            given = load_labels(d.labels, n_obs, n_act, cfg.env.target)
            if len(given) + d.rounds * d.starts * d.steps > d.max_pairs:
                raise RecipeError(f"distill.max_pairs={d.max_pairs} is below the {len(given)} given pairs and the "
                                  f"{d.rounds * d.starts * d.steps} of the rounds")
            self.dagger.buffer.extend(given.to(cfg.env.device))
        self.round, self.validations, self.history = 0, 0, []

    # -- checkpoints -----------------------------------------------------------------------------
    @property
    def checkpoint(self) -> Path:
        return self.run.path / DISTILL_CHECKPOINT

    def state_dict(self) -> dict:
        data = self.dagger.pairs()
        return {"format": TRAINING_FORMAT, "version": VERSION, "stage": "distill", "commit": self.run.commit,
                "config": OmegaConf.to_container(self.cfg), "round": self.round, "validations": self.validations,
                "updates": self.dagger.updates, "history": self.history, "actor": self.actor.state_dict(),
                "critic": self.critic.state_dict(), "optimizer": self.dagger.optimizer.state_dict(),
                "labels": {k: data[k].clone() for k in LABEL_KEYS}, "torch_rng": torch.get_rng_state(),
                "env_rng": self.env.base_env.rng.get_state(), "mix_rng": self.dagger.generator.get_state(),
                "reflect_rng": None if self.reflection is None else self.reflection.generator.get_state(),
                "best_score": self.run.best_score}

    def load_state_dict(self, ckpt: dict) -> None:
        try:
            self.actor.load_state_dict(ckpt["actor"])
            self.critic.load_state_dict(ckpt["critic"])
            self.dagger.optimizer.load_state_dict(ckpt["optimizer"])
        except (RuntimeError, KeyError, ValueError) as err:
            raise CheckpointError(f"distillation checkpoint does not fit this recipe's parts: {err}") from None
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

    def save_checkpoint(self) -> Path:
        return self.run.save_checkpoint(self.state_dict(), self.checkpoint)

    # -- the rounds --------------------------------------------------------------------------------
    def beta(self, r: int) -> float:
        """Teacher share of round ``r``: ``distill.beta ** r`` (1 in round 0); with labels given (their
        round 0 is behind them) ``distill.beta ** (r + 1)``."""
        d = self.cfg.distill
        return d.beta ** (r + 1 if d.labels else r)

    def validate(self) -> dict:
        self.validations += 1
        return self.run.validate(self.actor, self.critic, 0, self.dagger.updates)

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
            stats = self.dagger.collect(starts.reshape(-1, self.plant.grid_size), d.steps, self.beta(r))
            fit = self.dagger.fit(d.fit_updates)
            self.round += 1
            final = torch.tensor(stats["final_distance"])
            entry = {"round": r, "beta": self.beta(r), "teacher_share": stats["teacher_share"], "pairs": stats["pairs"],
                     "buffer": stats["buffer"], "diverged": stats["diverged"], "r2_before": _finite(stats["r2_before"]),
                     "r2_after": _finite(self.dagger.r2()), "loss": fit["loss"], "teacher_skipped": self.teacher.stats["skipped"],
                     "reached": int((final < self.cfg.eval.success_distance).sum()),
                     "teacher_s": self.teacher.stats["seconds"], "wall_s": time.perf_counter() - t_round}
            entry.update(self.validate())
            self.history.append(entry)
            save_labels(self.run.path / "labels.pt", self.dagger.pairs(), self.cfg, self.run.commit)
            self.save_checkpoint()
            self.log("distill round " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                                  for k, v in entry.items()))
            if self.stop is not None and self.stop.requested and self.round < d.rounds:
                raise Interrupted(self.stop.signum, f"stopped by {self.stop.name} after distillation round "
                                  f"{self.round}/{d.rounds}; checkpoint in {self.checkpoint}; resume with: "
                                  f"{self.run.resume_command()}")
        self.run.save_policy(self.actor, self.critic, 0, self.dagger.updates)
        self.save_checkpoint()
        return self.summary(time.perf_counter() - t0)

    def summary(self, wall_s: float = 0.0) -> dict:
        """What the distillation did so far, in the trainers' statistics keys."""
        return {"rounds": self.round, "pairs": len(self.dagger.buffer), "updates": self.dagger.updates, "frames": 0,
                "validations": self.validations, "wall_s": wall_s, "history": self.history}


__all__ = ["DISTILL_CHECKPOINT", "DistillTrainer", "LABELS_FORMAT", "load_labels", "save_labels", "shipped_labels"]
