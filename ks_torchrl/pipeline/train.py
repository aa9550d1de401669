"""Training, read top to bottom: ``ks-torchrl train recipe=E2 key=value ...`` (``make train TARGET=E2``).

recipe -> run folder -> parts (env, actor and critic, exploration, buffer, loss, optimizer,
logger; each a ``make_*`` of :mod:`ks_torchrl.agents.ddpg` or :mod:`ks_torchrl.envs`) -> one
update function -> the loop (collect, check, store, update, adapt the noise, validate, log,
checkpoint) -> the final policy -> the evaluation. ``loss.algorithm=apg`` trains the same actor
by :class:`~ks_torchrl.agents.apg.APG` through the plant's closed loop instead, and
``apg.finetune=true`` ends a DDPG/TD3 run with it (the DDPG policies are kept as
``policy_ddpg.pt`` and ``policy_ddpg_best.pt``). What a run writes: :mod:`ks_torchrl.pipeline.run`.
"""
from __future__ import annotations

import contextlib
import functools
import sys
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from tensordict.nn import CudaGraphModule
from tqdm import tqdm

from ..agents.apg import APG
from ..agents.shac import SHAC, make_value
from ..agents.ddpg import (buffer_capacity, exploration_parts, make_actor_critic, make_buffer, make_collector,
                           make_exploration, make_optimizer)
from ..agents.losses import make_loss, stored_keys
from ..agents.nstep import NStepReturns
from ..envs.make import make_env
from .checkpoint import (POLICY_FORMAT, TRAINING_FORMAT, VERSION, CheckpointError, load_checked,
                         restore_training_state, training_state)
from .config import load_config, policy_file, saved_config
from .distill import DISTILL_CHECKPOINT, DistillTrainer
from .evaluate import evaluate_policy, load_policy
from .faults import Interrupted, StopRequest, WorkerLost, resident_memory_mb
from .run import RunFolder, setup
from .watchdog import CollectionStopped, CollectorWatchdog


def check_finite(batch) -> None:
    """NaNs and infs never enter the replay buffer: refuse the batch and name the keys."""
    bad = [k for k, v in batch.items(True, True) if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        raise FloatingPointError(f"non-finite values in collected keys {bad}; the batch was not stored")


def make_update(cfg: DictConfig, loss, optimizer):
    """The one gradient update ``update(sample, actor_on) -> (critic loss, actor loss)``.

    Critic and actor losses, backward, gradient clip and Adam step on one replay sample. TD3's
    delayed actor is written where it happens: on a critic-only update (``actor_on=False``) the
    actor gets no gradient, so Adam leaves it (its momentum included) alone.

    ``compile=true`` compiles the loss module's forward and backward (one graph each: the
    TensorDict and parameter bookkeeping of DDPGLoss is traced away); the fused Adam step, the
    foreach clip and the soft update stay eager, one kernel each already (compiling them too broke
    the graph twice and measured slower, docs/performance.md). ``cudagraphs=true`` wraps the whole
    update in tensordict's ``CudaGraphModule`` (one graph per ``actor_on``, capturable Adam), as
    TorchRL's sota-implementations do; without CUDA it passes through.
    """
    loss_forward = torch.compile(loss) if cfg.compile else loss
    actor_params = list(loss.actor_network_params.flatten_keys().values(True, True))
    params = [p for group in optimizer.param_groups for p in group["params"]]
    critic_key = "loss_qvalue" if cfg.loss.algorithm == "td3" else "loss_value"

    def update(sample, actor_on: bool):
        out = loss_forward(sample)
        critic_loss, actor_loss = out[critic_key], out["loss_actor"]
        optimizer.zero_grad(set_to_none=True)
        (critic_loss + (actor_loss if actor_on else 0.0 * actor_loss)).backward()
        if not actor_on:
            for p in actor_params:
                p.grad = None
        torch.nn.utils.clip_grad_norm_(params, cfg.optim.grad_clip)
        optimizer.step()
        return critic_loss.detach(), actor_loss.detach()

    if not cfg.cudagraphs:
        return update

    def as_tensordict(sample, actor_on: bool) -> TensorDict:
        critic_loss, actor_loss = update(sample, actor_on)
        return TensorDict(critic=critic_loss, actor=actor_loss, td_error=sample.get("td_error").detach())

    graphs = {flag: CudaGraphModule(functools.partial(as_tensordict, actor_on=flag), in_keys=[], out_keys=[], warmup=5,
                                    device=cfg.env.device) for flag in (True, False)}

    def graphed(sample, actor_on: bool):
        # the graph works on its own copy of the sample: hand the TD errors back for the priorities
        out = graphs[actor_on](sample).clone()
        sample.set("td_error", out["td_error"])
        return out["critic"], out["actor"]

    return graphed


class Trainer:
    """DDPG or TD3 from a recipe: the parts, the loop, and the checkpoint's content.

    ``stop``: a :class:`~ks_torchrl.pipeline.faults.StopRequest`; when it is set (SIGTERM,
    SIGINT) the loop writes its checkpoint after the current batch and raises
    :class:`~ks_torchrl.pipeline.faults.Interrupted`.
    """

    def __init__(self, cfg: DictConfig, run, log=print, stop: StopRequest | None = None):
        self.cfg, self.log, self.stop = cfg, log, stop
        self.run = run if isinstance(run, RunFolder) else RunFolder(run, cfg)
        setup(cfg)
        # with collector workers, this env only gives the specs of one worker's env to the policy
        workers = cfg.collector.num_workers
        self.env = make_env(cfg, batch=cfg.env.num_envs // workers if workers > 0 else None)
        self.actor, self.critic = make_actor_critic(cfg, self.env)
        self.explorer = make_exploration(cfg, self.actor, self.env)
        self.param_noise, self.ou = exploration_parts(self.explorer)
        self.buffer = make_buffer(cfg)
        self.loss, self.target_update = make_loss(cfg, self.actor, self.critic, self.env)
        self.optimizer = make_optimizer(cfg, self.loss)
        self.update_fn = make_update(cfg, self.loss, self.optimizer)
        self.n_step = NStepReturns(cfg.loss.gamma, cfg.loss.n_steps) if cfg.loss.n_steps > 1 else None
        self.stored_keys = stored_keys(self.loss, cfg.loss.n_steps)   # what a buffer row holds: what the loss reads
        self.logger = self.run.make_logger()
        self.frames = self.updates = self.batches = self.validations = 0
        self.memory = []   # (frames, resident MB) at the start and at each checkpoint

    # -- checkpoints -----------------------------------------------------------------------------
    def _parts(self) -> dict:
        return {"loss": self.loss, "actor": self.actor, "critic": self.critic, "optimizer": self.optimizer,
                "explorer": self.explorer}

    def _generators(self) -> dict:
        return {"param_noise": self.param_noise.generator if self.param_noise else None, "env": self.env.base_env.rng}

    def state_dict(self) -> dict:
        return training_state(self.cfg, {"frames": self.frames, "updates": self.updates, "batches": self.batches,
                                         "validations": self.validations},
                              self._parts(), self.buffer, self._generators(), self.run.best_score, self.run.commit)

    def load_state_dict(self, ckpt: dict) -> None:
        state = restore_training_state(ckpt, self._parts(), self.buffer, buffer_capacity(self.cfg), self._generators())
        self.frames, self.updates, self.batches = state["frames"], state["updates"], state["batches"]
        self.validations = state["validations"]
        self.run.best_score = state["best_score"]

    def save_checkpoint(self) -> Path:
        path = self.run.save_checkpoint(self.state_dict())
        self._log_memory("checkpoint")
        return path

    def _log_memory(self, when: str) -> None:
        rss = resident_memory_mb()
        self.memory.append((self.frames, rss))
        self.log(f"{when} at {self.frames} frames: resident memory {rss:.0f} MB")
        self.log_scalars({"resident_memory_mb": rss})

    def _watch(self, collector) -> CollectorWatchdog:
        """The watchdog over a worker collector (:mod:`ks_torchrl.pipeline.watchdog`)."""
        col = self.cfg.collector
        return CollectorWatchdog(collector, col.backend, stop=self.stop, stall_factor=col.stall_factor,
                                 stall_floor_s=col.stall_floor_s)

    def _stopped(self, path, what: str = "") -> Interrupted:
        return Interrupted(self.stop.signum, f"stopped by {self.stop.name}{what} at {self.frames}/"
                           f"{self.cfg.collector.total_frames} frames, {self.updates} updates; checkpoint in {path}; "
                           f"resume with: {self.run.resume_command()}")

    def save_policy(self, name: str = "policy.pt") -> Path:
        return self.run.save_policy(self.actor, self.critic, self.frames, self.updates, name)

    def validate(self) -> dict:
        self.validations += 1
        return self.run.validate(self.actor, self.critic, self.frames, self.updates)

    # -- updates ---------------------------------------------------------------------------------
    def update(self) -> dict:
        """``optim.updates_per_batch`` updates, each on a fresh sample; TD3 updates its actor every
        ``loss.td3_actor_every`` of them."""
        cfg = self.cfg
        every = cfg.loss.td3_actor_every if cfg.loss.algorithm == "td3" else 1
        losses = []
        with self._compiled_stance():
            for _ in range(cfg.optim.updates_per_batch):
                sample = self.buffer.sample()
                losses.append(self.update_fn(sample, self.updates % every == 0))
                if cfg.buffer.prioritized:
                    self.buffer.update_tensordict_priority(sample)
                self.target_update.step()
                self.updates += 1
        critic, actor = (torch.stack(column).mean() for column in zip(*losses))
        return {"loss_critic": float(critic), "loss_actor": float(actor)}

    def _compiled_stance(self):
        """After the first compiled updates, skip the re-evaluation of Dynamo's guards.

        Every update calls the compiled loss on a sample of the same keys, shapes and dtypes, with
        the same modules, so the guards (about 260 us a call over the TensorDict and the
        parameters, measured) can only pass; ``skip_guard_eval_unsafe`` still tells apart the
        compiled entries that exist. Eager runs, and the first updates of a compiled run, keep
        the default stance.
        """
        if not self.cfg.compile or self.updates < 2 * self.cfg.optim.updates_per_batch:
            return contextlib.nullcontext()
        return torch.compiler.set_stance("default", skip_guard_eval_unsafe=True)

    # -- the loop ----------------------------------------------------------------------------------
    def log_scalars(self, metrics: dict) -> None:
        if self.logger is not None:
            for key, value in metrics.items():
                self.logger.log_scalar(key, value, step=self.frames)

    def train(self) -> dict:
        """The loop over the collector until ``collector.total_frames``; with collector workers, each
        call into them is watched (:class:`~ks_torchrl.pipeline.watchdog.CollectorWatchdog`): a
        dead or stuck worker is :class:`WorkerLost` and a signal :class:`Interrupted`, each after
        the checkpoint of the last whole batch, and the workers end with the run however it ends."""
        cfg = self.cfg
        total = cfg.collector.total_frames
        collector = make_collector(cfg, self.env, self.explorer, total_frames=max(total - self.frames, 1))
        watchdog = self._watch(collector) if cfg.collector.num_workers > 0 else None
        bar = tqdm(total=total, initial=self.frames, unit="frame", dynamic_ncols=True, file=sys.stderr, disable=None)
        t0 = time.perf_counter()
        self._log_memory("start")
        try:
            if watchdog is not None:
                self.log(f"{watchdog.describe()}; stall limit max({cfg.collector.stall_floor_s:g} s, "
                         f"{cfg.collector.stall_factor:g} x median batch time)")
                watchdog.update_policy_weights_(self.explorer)   # workers start from the trainer's weights
            # without workers the env steps in this process: nothing there can hang
            self._loop(watchdog.batches() if watchdog is not None else collector, bar, watchdog)
        except CollectionStopped:   # a signal while the run waited for its workers: the last whole batch is kept
            raise self._stopped(self.save_checkpoint(), " while collecting") from None
        except WorkerLost as err:   # the trainer's state is that of the last whole batch: keep it
            path = self.save_checkpoint()
            if self.stop is not None and self.stop.requested:   # a signal to the process group also ended the workers
                raise self._stopped(path) from None
            raise WorkerLost(f"{err}; checkpoint at {self.frames} frames in {path}; resume with: "
                             f"{self.run.resume_command()}") from None
        finally:
            bar.close()
            if watchdog is not None:
                watchdog.close()
            else:
                collector.shutdown()
        self.save_checkpoint()
        self.save_policy()
        return {"frames": self.frames, "updates": self.updates, "validations": self.validations,
                "wall_s": time.perf_counter() - t0, "memory_mb": self.memory}

    def _loop(self, batches, bar, watchdog=None) -> None:
        """Collect, check, store, update, adapt the noise, validate, log, checkpoint; stop when asked;
        send the new weights to the collector's workers (through ``watchdog``) for the next batch."""
        cfg, total = self.cfg, self.cfg.collector.total_frames
        next_checkpoint = (self.frames // cfg.checkpoint_every + 1) * cfg.checkpoint_every
        every_val = cfg.eval.every_frames
        next_val = (self.frames // every_val + 1) * every_val if every_val > 0 else None
        progress = Progress(self.log, cfg.logger.progress_every_s, total, bar.disable)
        t0, frames0 = time.perf_counter(), self.frames
        for batch in batches:
            if self.frames >= total:
                break
            check_finite(batch)
            metrics = {"reward": float(batch["next", "reward"].mean()), "distance": float(batch["next", "distance"].mean())}
            done = batch["next", "done"].reshape(-1)
            if bool(done.any()):
                metrics["episode_final_distance"] = float(batch["next", "distance"].reshape(-1)[done].mean())
            stored = batch if self.n_step is None else self.n_step(batch)   # (plants, time) -> n-step targets
            self.buffer.extend(stored.reshape(-1).select(*self.stored_keys))
            batch = batch.reshape(-1)
            self.frames += batch.numel()
            self.batches += 1
            if self.ou is not None:
                self.ou.step(batch.numel())
            updated = self.frames >= cfg.collector.init_random_frames and len(self.buffer) >= cfg.optim.batch_size
            if updated:
                metrics.update(self.update())
            if self.param_noise is not None:
                key = cfg.network.actor_key
                metrics["param_noise_distance"] = self.param_noise.adapt(
                    batch[key].reshape(-1, self.param_noise.n_plants, batch[key].shape[-1]))
                metrics["param_noise_sigma"] = float(self.param_noise.sigma)
            if next_val is not None and self.frames >= next_val:
                metrics.update(self.validate())
                next_val += every_val
            metrics["updates"] = self.updates
            metrics["frames_per_s"] = (self.frames - frames0) / (time.perf_counter() - t0 + 1e-9)
            if self.batches % cfg.logger.log_every == 0:
                self.log_scalars(metrics)
            bar.update(batch.numel())
            bar.set_postfix({k: f"{metrics[k]:.3g}" for k in ("reward", "distance", "loss_critic", "loss_actor")
                             if k in metrics})
            progress.report(self.frames, self.updates, metrics)
            if self.frames >= next_checkpoint:
                self.save_checkpoint()
                next_checkpoint += cfg.checkpoint_every
            if self.stop is not None and self.stop.requested:   # a safe point: the batch is stored and learned from
                raise self._stopped(self.save_checkpoint())
            if updated and watchdog is not None:   # the batch is whole: a fault from here on loses nothing
                watchdog.update_policy_weights_()


class Progress:
    """A progress line every ``every_s`` seconds when stderr is not a terminal (a log file, a
    cluster job), where tqdm's bar is off: frames, updates/s and the last validation."""

    def __init__(self, log, every_s: float, total: int, enabled: bool):
        self.log, self.every_s, self.total, self.enabled = log, float(every_s), total, enabled and every_s > 0
        self.t0 = self.last = time.perf_counter()
        self.updates0 = None
        self.validation = None

    def report(self, frames: int, updates: int, metrics: dict) -> None:
        if "val/successes" in metrics:
            self.validation = f"{metrics['val/successes']} successes, mean final distance {metrics['val/final_distance']:.3f}"
        if not self.enabled:
            return
        if self.updates0 is None:
            self.updates0 = updates
        now = time.perf_counter()
        if now - self.last < self.every_s and frames < self.total:
            return
        self.last = now
        rate = (updates - self.updates0) / max(now - self.t0, 1e-9)
        self.log(f"frames {frames}/{self.total} ({100 * frames / self.total:.0f} %), {updates} updates, "
                 f"{rate:.0f} updates/s, {now - self.t0:.0f} s; last validation: {self.validation or '-'}")


class APGTrainer:
    """``loss.algorithm=apg`` (or ``apg.finetune``): the recipe's actor trained by
    :class:`~ks_torchrl.agents.apg.APG` through the closed loop of the recipe's plant, from starts
    of its training bank; same validation and files as :class:`Trainer`. Its state (actor,
    optimizer, iteration, generators, best validation) is written to ``checkpoints/apg.pt`` at
    each validation and when a stop is requested, and a resumed run goes on from there.

    Examples:
        >>> import tempfile
        >>> cfg = load_config("smoke", ["loss.algorithm=apg", "apg.iterations=2", "apg.batch=2",
        ...                             "apg.horizon=1.0", "logger.backend=none"])
        >>> stats = APGTrainer(cfg, tempfile.mkdtemp(), log=lambda *a: None).train()
        >>> stats["iterations"]
        2
    """

    def __init__(self, cfg: DictConfig, run, log=print, stop: StopRequest | None = None):
        # what it cannot model (sensor noise, delay) is refused by the recipe check
        self.cfg, self.log, self.stop = cfg, log, stop
        self.run = run if isinstance(run, RunFolder) else RunFolder(run, cfg)
        setup(cfg)
        settings = cfg[self.section]
        self.env = make_env(cfg, batch=settings.batch)          # its plant and its sampler: the training bank
        self.actor, self.critic = make_actor_critic(cfg, self.env)
        if settings.init:   # a policy file, or a shipped policy's name (E1, seeds/E1_1)
            ckpt = load_checked(policy_file(settings.init) or settings.init, POLICY_FORMAT, required=("config", "actor", "critic"))
            self.load_weights(ckpt["actor"], ckpt["critic"], f"{self.section}.init={settings.init}")
        self.algo = self.make_algorithm()
        self.loop_iteration, self.validations, self.history = 0, 0, []

    section = "apg"   # the recipe's section of the trainer's settings, and the stage's name

    def make_algorithm(self):
        cfg, a = self.cfg, self.cfg.apg
        return APG(self.env.base_env.plant, self.actor.module, horizon=a.horizon, frames=cfg.env.frame_stack,
                   objective=a.objective, action_cost=cfg.env.action_cost, success_distance=cfg.eval.success_distance,
                   tau=a.tau, lr=a.lr, grad_clip=cfg.optim.grad_clip, policy_input=cfg.network.actor_key)

    @property
    def apg(self):
        return self.algo

    def load_weights(self, actor_state: dict, critic_state: dict, source: str) -> None:
        """Start from a controller trained otherwise (e.g. by DDPG): APG then fine-tunes its actor
        through the closed loop; the critic is only kept for the policy file."""
        try:
            self.actor.load_state_dict(actor_state)
            self.critic.load_state_dict(critic_state)
        except RuntimeError as err:
            raise ValueError(f"{source}: its networks do not fit this recipe's: {err}") from None
        if hasattr(self, "algo"):   # the algorithm's parts built on the networks start from the new weights
            self.algo = self.make_algorithm()

    # -- checkpoints -----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"format": TRAINING_FORMAT, "version": VERSION, "stage": self.section, "commit": self.run.commit,
                "config": OmegaConf.to_container(self.cfg), "loop_iteration": self.loop_iteration,
                "iterations": self.algo.iterations, "skipped": self.algo.skipped, "validations": self.validations,
                "history": self.history, "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "optimizer": self.algo_state(), "torch_rng": torch.get_rng_state(),
                "env_rng": self.env.base_env.rng.get_state(), "best_score": self.run.best_score}

    def algo_state(self) -> dict:
        return self.algo.optimizer.state_dict()

    def load_algo_state(self, state: dict) -> None:
        self.algo.optimizer.load_state_dict(state)

    def load_state_dict(self, ckpt: dict) -> None:
        try:
            self.actor.load_state_dict(ckpt["actor"])
            self.critic.load_state_dict(ckpt["critic"])
            if ckpt.get("stage", "apg") != self.section:
                raise ValueError(f"it is a {ckpt.get('stage')!r} stage's checkpoint, not {self.section!r}'s")
            self.load_algo_state(ckpt["optimizer"])
        except (RuntimeError, KeyError, ValueError) as err:
            raise CheckpointError(f"{self.section.upper()} checkpoint does not fit this recipe's parts: {err}") from None
        torch.set_rng_state(ckpt["torch_rng"])
        self.env.base_env.rng.set_state(ckpt["env_rng"])
        self.loop_iteration, self.validations, self.history = ckpt["loop_iteration"], ckpt["validations"], ckpt["history"]
        self.algo.iterations, self.algo.skipped = ckpt["iterations"], ckpt["skipped"]
        self.run.best_score = ckpt["best_score"]

    def save_checkpoint(self) -> Path:
        return self.run.save_checkpoint(self.state_dict(), self.run.apg_checkpoint)

    # -- iterations --------------------------------------------------------------------------------
    def step(self) -> dict:
        return self.algo.step(_sample_starts(self.env.base_env, self.cfg.apg.batch))

    def save_policy(self, name: str = "policy.pt") -> Path:
        return self.run.save_policy(self.actor, self.critic, 0, self.algo.iterations, name)

    def validate(self) -> dict:
        self.validations += 1
        return self.run.validate(self.actor, self.critic, 0, self.algo.iterations)

    def train(self) -> dict:
        a = self.cfg[self.section]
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
                self.log(f"{self.section} iteration {it}: " + ", ".join(f"{k} {v:.4g}" for k, v in stats.items()))
            if self.stop is not None and self.stop.requested and self.loop_iteration < a.iterations:
                path = self.save_checkpoint()
                raise Interrupted(self.stop.signum, f"stopped by {self.stop.name} at {self.section.upper()} iteration "
                                  f"{self.loop_iteration}/{a.iterations}; checkpoint in {path}; resume with: "
                                  f"{self.run.resume_command()}")
        self.save_policy()
        return {"iterations": self.algo.iterations, "skipped": self.algo.skipped, "validations": self.validations,
                "frames": 0, "updates": self.algo.iterations, "wall_s": time.perf_counter() - t0, "loss": self.history}


class SHACTrainer(APGTrainer):
    """``loss.algorithm=shac`` (or ``shac.finetune``): the recipe's actor trained by
    :class:`~ks_torchrl.agents.shac.SHAC` through the closed loop of the recipe's plant (a stage
    that uses the model), with the recipe's critic as its value (asymmetric: sensors and state);
    trajectories start from the training bank (and near the target, as the env's). Its first
    ``shac.warmup`` iterations train the value only. Validation, files and checkpoints as
    :class:`APGTrainer` (``checkpoints/apg.pt``, stage ``"shac"``).

    Examples:
        >>> import tempfile
        >>> cfg = load_config("smoke", ["loss.algorithm=shac", "shac.iterations=3", "shac.warmup=1", "shac.batch=2",
        ...                             "shac.horizon=0.5", "shac.value_updates=2", "logger.backend=none"])
        >>> stats = SHACTrainer(cfg, tempfile.mkdtemp(), log=lambda *a: None).train()
        >>> stats["iterations"]
        2
    """

    section = "shac"

    def make_algorithm(self):
        cfg, s = self.cfg, self.cfg.shac
        base = self.env.base_env
        sampler = functools.partial(_sample_starts, base)
        value = make_value(self.critic, self.actor.module, cfg.network.actor_key)
        return SHAC(base.plant, self.actor.module, value, sampler, reward=base.reward_fn if s.reward == "env" else s.reward,
                    horizon=s.horizon, batch=s.batch, frames=cfg.env.frame_stack, gamma=s.gamma, lmbda=s.lmbda,
                    actor_lr=s.actor_lr, value_lr=s.value_lr, value_updates=s.value_updates, value_batch=s.value_batch,
                    target_alpha=s.target_alpha, grad_clip=s.grad_clip, episode=cfg.env.horizon,
                    policy_input=cfg.network.actor_key, success_distance=cfg.eval.success_distance, tau=cfg.apg.tau,
                    generator=torch.Generator().manual_seed(cfg.seed))

    def algo_state(self) -> dict:
        return self.algo.state_dict()

    def load_algo_state(self, state: dict) -> None:
        self.algo.load_state_dict(state)

    def step(self) -> dict:
        return self.algo.step(train_actor=self.loop_iteration >= self.cfg.shac.warmup)


def _sample_starts(base, n: int) -> torch.Tensor:
    """``n`` starts from the env's sampler (training bank and near-target starts), ``(n, N)``."""
    return base.initial.sample(n, base.rng).to(base.device, base.plant.dtype).reshape(-1, base.plant.grid_size)


# -- the command ------------------------------------------------------------------------------------
def train(recipe: str = "E2", overrides=(), log=print) -> dict:
    """Train from a recipe (or resume a run with ``resume=<run dir>``), then evaluate.

    The run folder is locked for the process (a second process on it refuses); SIGTERM and
    SIGINT stop the run at its next safe point with a checkpoint and raise
    :class:`~ks_torchrl.pipeline.faults.Interrupted`, whose message is the ``resume=`` command.
    """
    cfg = load_config(recipe, [o for o in overrides if not o.startswith("resume=")])
    resume = next((o.split("=", 1)[1] for o in overrides if o.startswith("resume=")), "") or cfg.resume
    ckpt = apg_ckpt = distill_ckpt = None
    if resume:
        run = RunFolder(resume, cfg)
        if not run.path.is_dir():
            raise CheckpointError(f"no checkpoint at {run.checkpoint}: there is no run folder {run.path}")
        run.acquire()
    else:
        run = RunFolder.new(cfg)
    try:
        if resume:
            if run.lock.took_over:
                log(f"took over the lock of {run.path} left by {run.lock.took_over} (that process is gone)")
            if run.apg_checkpoint.is_file():
                apg_ckpt = load_checked(run.apg_checkpoint, TRAINING_FORMAT, required=("config", "actor", "loop_iteration"))
            distill = run.path / DISTILL_CHECKPOINT
            if run.checkpoint.is_file() or (apg_ckpt is None and not distill.is_file()):
                ckpt = load_checked(run.checkpoint, TRAINING_FORMAT, required=("config", "loss", "buffer", "frames"))
            if distill.is_file():
                distill_ckpt = load_checked(distill, TRAINING_FORMAT, required=("config", "actor", "round"))
            saved = ckpt or apg_ckpt or distill_ckpt
            cfg = saved_config(saved["config"])
            run.cfg = cfg
            log(f"resuming {run.path} at " + (f"{ckpt['frames']} frames, {ckpt['updates']} updates" if ckpt else "")
                + (f"{', ' if ckpt else ''}{apg_ckpt.get('stage', 'apg').upper()} iteration {apg_ckpt['loop_iteration']}" if apg_ckpt else "")
                + ("" if ckpt or apg_ckpt else f"distillation round {saved['round']}"))
        with StopRequest() as stop:
            return _train(cfg, run, ckpt, apg_ckpt, stop, log, distill_ckpt)
    finally:
        run.lock.release()


def _train(cfg: DictConfig, run: RunFolder, ckpt, apg_ckpt, stop: StopRequest, log, distill_ckpt=None) -> dict:
    if cfg.loss.algorithm == "distill":
        return _distill(cfg, run, distill_ckpt, apg_ckpt, stop, log)
    if cfg.loss.algorithm in ("apg", "shac"):
        trainer = (APGTrainer if cfg.loss.algorithm == "apg" else SHACTrainer)(cfg, run, log=log, stop=stop)
        if apg_ckpt is not None:
            trainer.load_state_dict(apg_ckpt)
        stats = trainer.train()
        log(f"trained {stats['iterations']} {trainer.section.upper()} iterations in {stats['wall_s']:.0f} s; "
            f"policy in {run.path / 'policy.pt'}")
        return evaluate_run(run, trainer.actor, stats, log)
    trainer = Trainer(cfg, run, log=log, stop=stop)
    if ckpt is not None:
        trainer.load_state_dict(ckpt)
    elif trainer.logger is not None and hasattr(trainer.logger, "log_hparams"):
        trainer.logger.log_hparams(OmegaConf.to_container(cfg))
    stats = trainer.train()
    log(f"trained {stats['frames']} frames, {stats['updates']} updates in {stats['wall_s']:.0f} s; "
        f"policy in {run.path / 'policy.pt'}")
    if cfg.apg.finetune or cfg.shac.finetune:
        return _finetune_apg(trainer, stats, apg_ckpt, log)
    result = evaluate_run(run, trainer.actor, stats, log)
    trainer.log_scalars({"eval/success_rate": result["success_rate"],
                         "eval/final_distance": sum(result["final_distance"]) / result["n"]})
    return result


def evaluate_run(run: RunFolder, actor, stats: dict, log, extra=None) -> dict:
    """The end of a run: the final and the best validated policy on the evaluation bank, in ``eval.json``
    (with ``extra`` merged in)."""
    cfg = run.cfg
    result = {**evaluate_policy(cfg, actor), **(extra or {})}
    result.update(frames=stats["frames"], updates=stats["updates"], train_wall_s=stats["wall_s"],
                  validations=stats.get("validations"), resident_memory_mb=stats.get("memory_mb"),
                  run_dir=str(run.path), policy="policy.pt", commit=run.commit)
    best = run.path / "policy_best.pt"
    if best.exists():
        best_result = evaluate_policy(cfg, load_policy(best)[1])
        log(f"final policy: {result['successes']}/{result['n']}; best validated policy: "
            f"{best_result['successes']}/{best_result['n']}")
        result["best_validated"] = best_result
    return run.write_eval(result)


def _distill(cfg: DictConfig, run: RunFolder, distill_ckpt, apg_ckpt, stop: StopRequest, log) -> dict:
    """``loss.algorithm=distill``: DAgger of the MPC into the sensor actor
    (:class:`~ks_torchrl.pipeline.distill.DistillTrainer`), then with ``apg.finetune=true`` its
    fine-tuning by APG (the distilled policies kept as ``policy_distill.pt`` and
    ``policy_distill_best.pt``, the final one evaluated in ``eval.json["distill"]``)."""
    trainer = DistillTrainer(cfg, run, log=log, stop=stop)
    if distill_ckpt is not None:
        trainer.load_state_dict(distill_ckpt)
        log(f"resuming the distillation after round {trainer.round}")
    if apg_ckpt is None or not cfg.apg.finetune:
        stats = trainer.train()
    else:   # the distillation was complete when the fine-tuning was stopped
        stats = trainer.summary()
    log(f"distilled in {stats['wall_s']:.0f} s: {stats['rounds']} rounds, {stats['pairs']} labelled pairs, "
        f"{stats['updates']} regression steps; policy in {run.path / 'policy.pt'}")
    extra = {"distill_rounds": stats["history"], "distill_pairs": stats["pairs"], "distill_wall_s": stats["wall_s"]}
    if not (cfg.apg.finetune or cfg.shac.finetune):
        return evaluate_run(run, trainer.actor, stats, log, extra=extra)
    return _finetune_apg(trainer, stats, apg_ckpt, log, stage="distill", extra=extra)


def _finetune_apg(trainer, stats: dict, apg_ckpt, log, stage: str = "ddpg", extra=None) -> dict:
    """``apg.finetune=true`` (or ``shac.finetune=true``): the final DDPG/TD3 (or distilled,
    ``stage="distill"``) actor fine-tuned through the differentiable closed loop by
    :class:`APGTrainer` (``apg.*``) or :class:`SHACTrainer` (``shac.*``, its value starting from
    the stage's critic). The
    stage's policies are kept as ``policy_<stage>.pt`` and ``policy_<stage>_best.pt``, the final
    one evaluated (``eval.json[<stage>]``); ``policy.pt`` is the fine-tuned actor and
    ``policy_best.pt`` the best on the validation bank of the stage's actor and the fine-tuning's
    validations."""
    cfg, run = trainer.cfg, trainer.run
    tuner_class = SHACTrainer if cfg.shac.finetune else APGTrainer
    name = tuner_class.section.upper()
    before = evaluate_policy(cfg, trainer.actor)
    before.update(frames=stats["frames"], updates=stats["updates"], train_wall_s=stats["wall_s"], policy=f"policy_{stage}.pt")
    log(f"{stage} policy before fine-tuning: {before['successes']}/{before['n']} within "
        f"{cfg.eval.success_within:g}; fine-tuning by {name} for {cfg[tuner_class.section].iterations} iterations")
    for policy in ("policy", "policy_best"):
        kept = run.path / f"{policy.replace('policy', f'policy_{stage}')}.pt"
        if (run.path / f"{policy}.pt").exists() and not kept.exists():   # a resumed run keeps the first ones
            (run.path / f"{policy}.pt").replace(kept)
    run.best_score = None
    apg = tuner_class(cfg, run, log=log, stop=trainer.stop)
    apg.load_weights(trainer.actor.state_dict(), trainer.critic.state_dict(), f"the {stage} stage")
    if apg_ckpt is not None:   # a resumed fine-tuning goes on from its own checkpoint
        apg.load_state_dict(apg_ckpt)
    elif cfg[tuner_class.section].validate_every > 0:   # the fine-tuned best starts as the DDPG policy: never worse than it
        apg.validate()
    apg_stats = apg.train()
    log(f"fine-tuned {apg_stats['iterations']} {name} iterations in {apg_stats['wall_s']:.0f} s; "
        f"policy in {run.path / 'policy.pt'}")
    total = {**stats, "wall_s": stats["wall_s"] + apg_stats["wall_s"]}
    sec = tuner_class.section
    result = evaluate_run(run, apg.actor, total, log, extra={stage: before, f"{sec}_iterations": apg_stats["iterations"],
                                                             f"{sec}_skipped": apg_stats["skipped"],
                                                             f"{sec}_wall_s": apg_stats["wall_s"], **(extra or {})})
    if hasattr(trainer, "log_scalars"):
        trainer.log_scalars({"eval/success_rate": result["success_rate"],
                             f"eval/{stage}_success_rate": before["success_rate"]})
    return result


__all__ = ["APGTrainer", "Progress", "SHACTrainer", "Trainer", "check_finite", "evaluate_run", "make_update", "setup", "train"]
