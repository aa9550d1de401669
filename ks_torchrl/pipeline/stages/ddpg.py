"""The ``ddpg`` stage: DDPG or TD3 (``loss.algorithm``) from TorchRL's parts, read top to bottom.

The parts (env, actor and critic, exploration, buffer, loss, optimizer, logger) are each a
``make_*`` of :mod:`ks_torchrl.agents.ddpg`, :mod:`ks_torchrl.agents.losses` or
:mod:`ks_torchrl.envs`; :func:`make_update` is the one gradient update, wrapped once for
``torch.compile`` and once for CUDA graphs. :meth:`DDPGStage.train` is the loop, as TorchRL's
sota-implementations write it: for each batch of the collector, check it, store it, update,
adapt the noise, validate on schedule, log, checkpoint. The watchdog over collector workers, the
stop request and the faults wrap the collector (:meth:`DDPGStage.collection`).
"""
from __future__ import annotations

import contextlib
import functools
import time

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from tensordict.nn import CudaGraphModule
from torchrl.modules import set_recurrent_mode

from ...agents.ddpg import (TRAJECTORY_KEY, buffer_capacity, exploration_parts, make_actor_critic, make_buffer,
                            make_collector, make_exploration, make_optimizer)
from ...agents.losses import MemoryBurnIn, make_loss, stored_keys
from ...agents.nstep import NStepReturns
from ...envs.make import local_policy, make_env
from ..checkpoint import restore_training_state, training_state
from ..faults import WorkerLost, resident_memory_mb
from ..progress import Every, Progress
from ..watchdog import CollectionStopped, CollectorWatchdog
from .base import Policy, StageBase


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
    sequences = cfg.buffer.slice_len > 0   # a memory actor over (sequences, steps): TorchRL's recurrent mode
    actor_params = list(loss.actor_network_params.flatten_keys().values(True, True))
    params = [p for group in optimizer.param_groups for p in group["params"]]
    critic_key = "loss_qvalue" if cfg.loss.algorithm == "td3" else "loss_value"

    def update(sample, actor_on: bool):
        with set_recurrent_mode(sequences):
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


class DDPGStage(StageBase):
    """DDPG or TD3 from a recipe: the parts, the loop, and the checkpoint's content
    (``checkpoints/ddpg.pt``). A first stage: it trains from scratch.

    Examples:
        >>> import tempfile
        >>> from ks_torchrl.pipeline.config import load_config
        >>> cfg = load_config("smoke", ["logger.backend=none", "collector.total_frames=80"])
        >>> stats = DDPGStage(cfg, tempfile.mkdtemp(), log=lambda *a: None).train()
        >>> stats["frames"], stats["updates"] > 0
        (80, True)
    """

    name = "ddpg"

    def __init__(self, cfg: DictConfig, run, log=print, stop=None, policy: Policy | None = None):
        super().__init__(cfg, run, log, stop)
        # with collector workers, this env only gives the specs of one worker's env to the policy
        workers = cfg.collector.num_workers
        self.env = make_env(cfg, batch=cfg.env.num_envs // workers if workers > 0 else None)
        self.actor, self.critic = make_actor_critic(cfg, self.env)
        self.start_from(policy)
        self.explorer = make_exploration(cfg, self.actor, self.env)
        self.param_noise, self.ou = exploration_parts(self.explorer)
        self.buffer = make_buffer(cfg)
        self.loss, self.target_update = make_loss(cfg, self.actor, self.critic, self.env)
        self.optimizer = make_optimizer(cfg, self.loss)
        self.update_fn = make_update(cfg, self.loss, self.optimizer)
        self.n_step = NStepReturns(cfg.loss.gamma, cfg.loss.n_steps) if cfg.loss.n_steps > 1 else None
        # a local policy: one agent per actuator (its TD errors per agent, one priority per transition: the largest)
        self.n_agents = self.env.observation_spec["agents"].shape[-1] if local_policy(cfg) else 0
        self.stored_keys = stored_keys(self.loss, cfg.loss.n_steps)   # what a buffer row holds: what the loss reads
        if cfg.buffer.slice_len:   # sequence replay: the episode of each row, and the memory's burn-in
            self.stored_keys.append(TRAJECTORY_KEY)
            self.burn_in = MemoryBurnIn(self.actor, cfg.buffer.burn_in)
        self.logger = self.run.make_logger()
        self.frames = self.updates = self.batches = 0
        self.updates_here = 0   # by this process: a resumed run compiles its loss again
        self.memory = []   # (frames, resident MB) at the start and at each checkpoint
        self.collector, self.carried = None, None   # the in-process collector; a resumed run's carried state

    def counters(self) -> tuple[int, int]:
        return self.frames, self.updates

    # -- checkpoints -----------------------------------------------------------------------------
    def _parts(self) -> dict:
        return {"loss": self.loss, "actor": self.actor, "critic": self.critic, "optimizer": self.optimizer,
                "explorer": self.explorer}

    def _generators(self) -> dict:
        reflect = self.buffer._transform[0] if len(getattr(self.buffer, "_transform", None) or []) else None
        return {"param_noise": self.param_noise.generator if self.param_noise else None, "env": self.env.base_env.rng,
                "buffer": self.buffer._rng, "reflect": getattr(reflect, "generator", None)}

    def state_dict(self) -> dict:
        counters = {"frames": self.frames, "updates": self.updates, "batches": self.batches,
                    "validations": self.validations}
        return {"stage": self.name, **training_state(self.cfg, counters, self._parts(), self.buffer, self._generators(),
                                                     self.run.best_score, self.run.commit),
                "collection": self.collection_state()}

    def load_state_dict(self, ckpt: dict) -> None:
        self.load_parts(ckpt, {})   # the stage it was written by
        state = restore_training_state(ckpt, self._parts(), self.buffer, buffer_capacity(self.cfg), self._generators())
        self.frames, self.updates, self.batches = state["frames"], state["updates"], state["batches"]
        self.validations, self.run.best_score = state["validations"], state["best_score"]
        if ckpt.get("collection") is not None:   # restored once the collector is built (restore_collection)
            self.carried = {**ckpt["collection"], "stage_generators": {k: ckpt.get(f"{k}_rng") for k in self._generators()},
                            "torch_rng": ckpt["torch_rng"], "explorer": ckpt["explorer"]}

    def collection_state(self) -> dict | None:
        """Where the in-process collection stands between two batches, as plain tensors: the
        collector's carried TensorDict (observations, frame history, step counts, the OU noise's
        state), the env's transforms' buffers (CatFrames' history) and generators, the plants'
        states and step counts. A resume restores it (:meth:`restore_collection`), so it goes on
        in the middle of the same episodes as the uninterrupted run, bit for bit. ``None`` with
        collector workers (each worker's env lives in its process: a resumed run starts new episodes)."""
        carrier = getattr(self.collector, "_carrier", None)
        if carrier is None:
            return None
        base, transform = self.env.base_env, self.env.transform
        return {"carrier": carrier.to_dict(), "transform": transform.state_dict(),
                "generators": [t.generator.get_state() if isinstance(getattr(t, "generator", None), torch.Generator)
                               else None for t in transform],
                "plants": base._state.clone(), "steps": base._steps.clone()}

    def restore_collection(self, collector) -> None:
        """A resumed run's collection state (:meth:`collection_state`) into the new in-process
        collector, after the reset it made when it was built; the env's and the global generators
        are set back to the checkpoint's, which that reset drew from, and so is the exploration's
        state (its noise and counters), which the collector's first call of the policy moved on."""
        saved, self.carried = self.carried, None
        if saved is None or getattr(collector, "_carrier", None) is None:
            return
        fresh, base, transform = collector._carrier, self.env.base_env, self.env.transform
        collector._carrier = TensorDict(saved["carrier"], batch_size=fresh.batch_size, device=fresh.device)
        transform.load_state_dict(saved["transform"])
        self.explorer.load_state_dict(saved["explorer"])
        for t, state in zip(transform, saved["generators"]):
            if state is not None:
                t.generator.set_state(state)
        base._state, base._steps = saved["plants"].to(base._state), saved["steps"].to(base._steps)
        for name, g in self._generators().items():
            if g is not None and saved["stage_generators"].get(name) is not None:
                g.set_state(saved["stage_generators"][name])
        torch.set_rng_state(saved["torch_rng"])

    def save_checkpoint(self):
        path = super().save_checkpoint()
        self._log_memory("checkpoint")
        return path

    def _log_memory(self, when: str) -> None:
        rss = resident_memory_mb()
        self.memory.append((self.frames, rss))
        self.log(f"{when} at {self.frames} frames: resident memory {rss:.0f} MB")
        self.log_scalars({"resident_memory_mb": rss})

    def where(self) -> str:
        return f" at {self.frames}/{self.cfg.collector.total_frames} frames, {self.updates} updates"

    # -- updates ---------------------------------------------------------------------------------
    def store(self, batch) -> dict:
        """A checked batch into the buffer (as n-step targets where ``loss.n_steps > 1``); its metrics."""
        metrics = {"reward": float(batch["next", "reward"].mean()), "distance": float(batch["next", "distance"].mean())}
        done = batch["next", "done"].reshape(-1)
        if bool(done.any()):
            metrics["episode_final_distance"] = float(batch["next", "distance"].reshape(-1)[done].mean())
        stored = batch if self.n_step is None else self.n_step(batch)   # (plants, time) -> n-step targets
        self.buffer.extend(stored.reshape(-1).select(*self.stored_keys))
        self.frames += batch.numel()
        self.batches += 1
        if self.ou is not None:
            self.ou.step(batch.numel())
        return metrics

    def update(self) -> dict:
        """``optim.updates_per_batch`` updates, each on a fresh sample; TD3 updates its actor every
        ``loss.td3_actor_every`` of them."""
        cfg = self.cfg
        every = cfg.loss.td3_actor_every if cfg.loss.algorithm == "td3" else 1
        losses = []
        with self._compiled_stance():
            for _ in range(cfg.optim.updates_per_batch):
                sample = self.buffer.sample()
                if cfg.buffer.slice_len:   # (sequences, steps), the burn-in steps dropped
                    sample = self.burn_in(sample.reshape(-1, cfg.buffer.slice_len))
                if self.n_agents and "priority_weight" in sample.keys():   # a transition's weight, each agent's loss
                    weight = sample.get("priority_weight")
                    sample.set("priority_weight", weight.unsqueeze(-1).expand(*weight.shape, self.n_agents))
                losses.append(self.update_fn(sample, self.updates % every == 0))
                if cfg.buffer.prioritized:
                    self.buffer.update_tensordict_priority(sample)
                self.target_update.step()
                self.updates += 1
                self.updates_here += 1
        critic, actor = (torch.stack(column).mean() for column in zip(*losses))
        return {"loss_critic": float(critic), "loss_actor": float(actor)}

    def _compiled_stance(self):
        """After the first compiled updates, skip the re-evaluation of Dynamo's guards.

        Every update calls the compiled loss on a sample of the same keys, shapes and dtypes, with
        the same modules, so the guards (about 260 us a call over the TensorDict and the
        parameters, measured) can only pass; ``skip_guard_eval_unsafe`` still tells apart the
        compiled entries that exist. Eager runs, and the first updates of a compiled run in each
        process (a resumed run compiles again), keep the default stance.
        """
        if (not self.cfg.compile or self.updates_here < 2 * self.cfg.optim.updates_per_batch
                or self.cfg.network.memory != "none"   # a recurrent actor's loss recompiles on some samples
                or self.n_agents):   # so does a local one's (MultiAgentMLP's vmap)
            return contextlib.nullcontext()
        return torch.compiler.set_stance("default", skip_guard_eval_unsafe=True)

    def adapt_noise(self, batch) -> dict:
        """The parameter noise's adaptation to the batch's perturbation (none without parameter noise)."""
        if self.param_noise is None:
            return {}
        key = self.param_noise.in_key   # the actor's input, or a memory actor's features
        distance = self.param_noise.adapt(batch[key].reshape(-1, self.param_noise.n_plants, batch[key].shape[-1]))
        return {"param_noise_distance": distance, "param_noise_sigma": float(self.param_noise.sigma)}

    # -- the loop ----------------------------------------------------------------------------------
    @contextlib.contextmanager
    def collection(self):
        """``(batches, sync)``: the collector's batches until ``collector.total_frames``, and ``sync()``
        that sends the new weights to its workers. With workers, each call into them is watched
        (:class:`~ks_torchrl.pipeline.watchdog.CollectorWatchdog`): a dead or stuck worker is
        :class:`WorkerLost` and a signal :class:`Interrupted`, each after the checkpoint of the last
        whole batch; the workers end with the stage however it ends. Without workers the env steps
        in this process: nothing there can hang."""
        cfg = self.cfg
        collector = make_collector(cfg, self.env, self.explorer,
                                   total_frames=max(cfg.collector.total_frames - self.frames, 1))
        if cfg.collector.num_workers == 0:
            self.collector = collector
            self.restore_collection(collector)
        watchdog = None
        if cfg.collector.num_workers > 0:
            watchdog = CollectorWatchdog(collector, cfg.collector.backend, stop=self.stop,
                                         stall_factor=cfg.collector.stall_factor, stall_floor_s=cfg.collector.stall_floor_s)
        try:
            if watchdog is None:
                yield collector, lambda: None
            else:
                self.log(f"{watchdog.describe()}; stall limit max({cfg.collector.stall_floor_s:g} s, "
                         f"{cfg.collector.stall_factor:g} x median batch time)")
                watchdog.update_policy_weights_(self.explorer)   # workers start from the trainer's weights
                yield watchdog.batches(), watchdog.update_policy_weights_
        except CollectionStopped:   # a signal while the run waited for its workers: the last whole batch is kept
            raise self.stopped(" while collecting" + self.where()) from None
        except WorkerLost as err:   # the trainer's state is that of the last whole batch: keep it
            path = self.save_checkpoint()
            if self.stop_requested:   # a signal to the process group also ended the workers
                raise self.stopped(self.where(), path) from None
            raise WorkerLost(f"{err}; checkpoint at {self.frames} frames in {path}; resume with: "
                             f"{self.run.resume_command()}") from None
        finally:
            if watchdog is not None:
                watchdog.close()
            else:
                collector.shutdown()

    def train(self) -> dict:
        """Collect, check, store, update, adapt the noise, validate, log, checkpoint, until
        ``collector.total_frames``; stop at a safe point when asked."""
        cfg, total = self.cfg, self.cfg.collector.total_frames
        checkpoint_due, validation_due = Every(cfg.checkpoint_every, self.frames), Every(cfg.eval.every_frames, self.frames)
        self._log_memory("start")
        with self.collection() as (batches, sync), Progress(self.log, self.logger, total, self.frames,
                                                            cfg.logger.progress_every_s, cfg.logger.log_every,
                                                            calls=self.batches) as progress:
            t0, frames0 = time.perf_counter(), self.frames   # after the collector (and its workers) started
            for batch in batches:
                if self.frames >= total:
                    break
                check_finite(batch)
                metrics = self.store(batch)
                learning = self.frames >= cfg.collector.init_random_frames and len(self.buffer) >= cfg.optim.batch_size
                if learning:
                    metrics.update(self.update())
                metrics.update(self.adapt_noise(batch))
                if validation_due(self.frames):
                    metrics.update(self.validate())
                metrics["updates"] = self.updates
                metrics["frames_per_s"] = (self.frames - frames0) / (time.perf_counter() - t0 + 1e-9)
                progress.step(self.frames, batch.numel(), metrics)
                if checkpoint_due(self.frames):
                    self.save_checkpoint()
                if self.stop_requested:   # a safe point: the batch is stored and learned from
                    raise self.stopped(self.where())
                if learning:   # the batch is whole: a fault from here on loses nothing
                    sync()
        self.save_checkpoint()
        self.save_policy()
        return self.summary(time.perf_counter() - t0)

    def summary(self, wall_s: float = 0.0) -> dict:
        return {"frames": self.frames, "updates": self.updates, "validations": self.validations, "wall_s": wall_s,
                "memory_mb": self.memory}

    def describe(self, stats: dict) -> str:
        return f"trained {stats['frames']} frames, {stats['updates']} updates in {stats['wall_s']:.0f} s"

    def log_scalars(self, metrics: dict) -> None:
        if self.logger is not None:
            for key, value in metrics.items():
                self.logger.log_scalar(key, value, step=self.frames)

    def begin(self) -> None:
        """A fresh (not resumed) stage: the recipe as the logger's hyperparameters."""
        if self.logger is not None and hasattr(self.logger, "log_hparams"):
            self.logger.log_hparams(OmegaConf.to_container(self.cfg))


__all__ = ["DDPGStage", "check_finite", "make_update"]
