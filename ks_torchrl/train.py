"""DDPG training loop for KS control, read top to bottom.

``ks-torchrl train recipe=E2 key=value ...`` (or ``make train TARGET=E2 ARGS="..."``):
recipe -> env, actor/critic, exploration, collector, buffer, loss, optimizer, logger ->
loop (collect, check, store, update, adapt noise, log, checkpoint) -> final policy ->
evaluation. Everything lives in ``runs/<name>/``: ``config.yaml``, the logger's files,
``checkpoints/latest.pt`` (everything needed to resume), ``policy.pt`` (actor and critic
only), ``policy_best.pt`` (the best on the validation bank) and ``eval.json``. With
``apg.finetune=true`` the final actor is then fine-tuned through the differentiable closed loop
(APG) and the DDPG policies are kept as ``policy_ddpg.pt`` and ``policy_ddpg_best.pt``.
"""
from __future__ import annotations

import copy
import functools
import json
import sys
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from tqdm import tqdm

from .agents.nstep import NStepReturns
from .agents.ddpg import (VALIDATION_BANK_SEED, buffer_capacity, make_actor_critic, make_buffer, make_collector,
                          make_env, make_exploration, make_logger, make_loss, make_optimizer, stored_keys)
from .checkpoint import (TRAINING_FORMAT, VERSION, CheckpointError, git_commit, load_checked, save_atomic,
                         save_policy_file)
from .config import load_config, saved_config
from .evaluate import evaluate_policy, load_policy, validation_score


def new_run_dir(cfg: DictConfig) -> Path:
    root = Path(cfg.run_dir)
    path, k = root / cfg.name, 1
    while path.exists():
        k += 1
        path = root / f"{cfg.name}-{k}"
    path.mkdir(parents=True)
    return path


def check_finite(batch) -> None:
    """NaNs and infs never enter the replay buffer: refuse the batch and name the keys."""
    bad = [k for k, v in batch.items(True, True) if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        raise FloatingPointError(f"non-finite values in collected keys {bad}; the batch was not stored")


def _map_rows(tree, fn):
    if isinstance(tree, dict):   # a shallow copy keeps the mapping's type and attributes (batch size)
        out = copy.copy(tree)
        for k, v in tree.items():
            out[k] = _map_rows(v, fn)
        return out
    return fn(tree) if isinstance(tree, torch.Tensor) else tree


def _map_storage(buffer_state: dict, fn) -> dict:
    """``buffer_state`` with ``fn`` applied to every tensor of its storage (the rest shared)."""
    storage = buffer_state["_storage"]
    if not isinstance(storage.get("_storage"), dict) or not storage["_storage"]:
        return buffer_state
    mapped = copy.copy(storage)
    mapped["_storage"] = _map_rows(storage["_storage"], fn)
    out = copy.copy(buffer_state)
    out["_storage"] = mapped
    return out


def filled_rows(buffer_state: dict) -> dict:
    """A replay buffer's state dict with its storage cut to the rows written so far.

    The storage is preallocated to its capacity on the first write; a checkpoint needs only the
    filled rows (``len(buffer)`` of them; the ring has not wrapped while the capacity is at most
    the run's frames). :func:`padded_rows` restores the capacity on load.
    """
    n = int(buffer_state["_storage"]["_len"])
    return _map_storage(buffer_state, lambda t: t[:n].clone())


def padded_rows(buffer_state: dict, capacity: int) -> dict:
    """Inverse of :func:`filled_rows`: zero rows appended up to ``capacity``."""
    def pad(t):
        if t.shape[0] >= capacity:
            return t
        return torch.cat([t, t.new_zeros((capacity - t.shape[0], *t.shape[1:]))])

    return _map_storage(buffer_state, pad)


class Trainer:
    """Holds the parts built from a recipe and runs the loop; ``state_dict`` is the checkpoint content."""

    def __init__(self, cfg: DictConfig, run_dir: Path, log=print):
        self.cfg, self.run_dir, self.log = cfg, Path(run_dir), log
        if cfg.threads > 0:
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        # with collector workers, this env only gives the specs of one worker's env to the policy
        workers = cfg.collector.num_workers
        self.env = make_env(cfg, batch=cfg.env.num_envs // workers if workers > 0 else None)
        self.actor, self.critic = make_actor_critic(cfg, self.env)
        self.explorer = make_exploration(cfg, self.actor, self.env)
        self.buffer = make_buffer(cfg)
        self.loss, self.target_update = make_loss(cfg, self.actor, self.critic, self.env)
        self.optimizer = make_optimizer(cfg, self.loss)
        self.n_step = NStepReturns(cfg.loss.gamma, cfg.loss.n_steps) if cfg.loss.n_steps > 1 else None
        self.logger = make_logger(cfg, self.run_dir)
        self.frames = self.updates = self.batches = 0
        self.best_score = None  # (successes, -mean final distance) of the best validation so far
        self.commit = git_commit()  # of the code that starts the run
        self.param_noise = self.explorer[0] if cfg.exploration.param_noise else None
        self.ou = self.explorer[-1] if cfg.exploration.ou_sigma > 0 else None
        self.stored_keys = stored_keys(self.loss, cfg.loss.n_steps)   # what a buffer row holds: what the loss reads
        # ``compile=true`` compiles the loss module's forward and its backward (one graph each:
        # the TensorDict and parameter bookkeeping of DDPGLoss is traced away). The fused Adam
        # step, the foreach gradient clip and the foreach soft update stay eager: they are one
        # kernel each already, and the optimizer breaks the graph (measured, README "Performance").
        self._loss_forward = torch.compile(self.loss) if cfg.compile else self.loss
        self._grad_params = [p for g in self.optimizer.param_groups for p in g["params"]]
        # ``cudagraphs=true``: the whole update (loss, backward, clip, Adam) is replayed as one CUDA
        # graph, as in TorchRL's sota-implementations (tensordict's ``CudaGraphModule``, one per
        # actor-update flag; Adam is built ``capturable``). Without CUDA the module passes through.
        self._graphs = None
        if cfg.cudagraphs:
            from tensordict.nn import CudaGraphModule

            self._graphs = {flag: CudaGraphModule(functools.partial(self._graphed_update, actor_on=flag),
                                                  in_keys=[], out_keys=[], warmup=5, device=cfg.env.device)
                            for flag in (True, False)}

    # -- one gradient update ---------------------------------------------------------------
    def _update_core(self, sample, actor_on: bool):
        """Loss, backward, gradient clip and Adam step on one sample: the critic and actor losses."""
        out = self._loss_forward(sample)
        critic_loss = out["loss_qvalue"] if "loss_qvalue" in out.keys() else out["loss_value"]
        total = critic_loss + (out["loss_actor"] if actor_on else 0.0 * out["loss_actor"])
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        if not actor_on:   # TD3's delayed actor: no gradient, so Adam leaves it (momentum included) alone
            for p in self.optimizer.param_groups[0]["params"]:
                p.grad = None
        torch.nn.utils.clip_grad_norm_(self._grad_params, self.cfg.optim.grad_clip)
        self.optimizer.step()
        return critic_loss.detach(), out["loss_actor"].detach()

    def _graphed_update(self, sample, actor_on: bool) -> TensorDict:
        critic, actor = self._update_core(sample, actor_on)
        return TensorDict(critic=critic, actor=actor, td_error=sample.get("td_error").detach())

    def _update_step(self, sample, actor_on: bool):
        if self._graphs is None:
            return self._update_core(sample, actor_on)
        # the graph works on its own copy of the sample: hand the TD errors back for the priorities
        out = self._graphs[actor_on](sample).clone()
        sample.set("td_error", out["td_error"])
        return out["critic"], out["actor"]

    def update(self) -> dict:
        critic_losses, actor_losses = [], []
        every = self.cfg.loss.td3_actor_every if self.cfg.loss.algorithm == "td3" else 1
        with self._compiled_stance():
            for _ in range(self.cfg.optim.updates_per_batch):
                sample = self.buffer.sample()
                c, a = self._update_step(sample, self.updates % every == 0)
                if self.cfg.buffer.prioritized:
                    self.buffer.update_tensordict_priority(sample)
                self.target_update.step()
                self.updates += 1
                critic_losses.append(c)
                actor_losses.append(a)
        return {"loss_critic": float(torch.stack(critic_losses).mean()),
                "loss_actor": float(torch.stack(actor_losses).mean())}

    def _compiled_stance(self):
        """After the first compiled updates, skip the re-evaluation of Dynamo's guards.

        Every update calls the compiled loss on a sample of the same keys, shapes and dtypes, with
        the same modules, so the guards (about 260 us a call over the TensorDict and the
        parameters, measured) can only pass; ``skip_guard_eval_unsafe`` still tells apart the
        compiled entries that exist. Eager runs, and the first updates of a compiled run, keep
        the default stance.
        """
        import contextlib

        if not self.cfg.compile or self.updates < 2 * self.cfg.optim.updates_per_batch:
            return contextlib.nullcontext()
        return torch.compiler.set_stance("default", skip_guard_eval_unsafe=True)

    # -- checkpoints -------------------------------------------------------------------------
    def state_dict(self) -> dict:
        pn = self.param_noise
        return {
            "format": TRAINING_FORMAT, "version": VERSION, "commit": self.commit,
            "config": OmegaConf.to_container(self.cfg), "frames": self.frames, "updates": self.updates,
            "batches": self.batches, "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
            "loss": self.loss.state_dict(), "optimizer": self.optimizer.state_dict(),
            "explorer": self.explorer.state_dict(), "param_noise_rng": pn.generator.get_state() if pn else None,
            "buffer": filled_rows(self.buffer.state_dict()), "torch_rng": torch.get_rng_state(),
            "env_rng": self.env.base_env.rng.get_state(), "best_score": self.best_score,
        }

    def load_state_dict(self, ckpt: dict) -> None:
        try:
            self.loss.load_state_dict(ckpt["loss"])
            self.actor.load_state_dict(ckpt["actor"])
            self.critic.load_state_dict(ckpt["critic"])
            self.optimizer.load_state_dict(ckpt["optimizer"])
            self.explorer.load_state_dict(ckpt["explorer"])
            self.buffer.load_state_dict(padded_rows(ckpt["buffer"], buffer_capacity(self.cfg)))
        except (RuntimeError, KeyError, ValueError) as err:
            raise CheckpointError(f"checkpoint does not fit this recipe's parts: {err}") from None
        if self.param_noise is not None and ckpt["param_noise_rng"] is not None:
            self.param_noise.generator.set_state(ckpt["param_noise_rng"])
        torch.set_rng_state(ckpt["torch_rng"])
        self.env.base_env.rng.set_state(ckpt["env_rng"])
        self.frames, self.updates, self.batches = ckpt["frames"], ckpt["updates"], ckpt["batches"]
        self.best_score = ckpt.get("best_score")

    def save_checkpoint(self) -> Path:
        path = self.run_dir / "checkpoints" / "latest.pt"
        save_atomic(self.state_dict(), path)
        return path

    def validate(self) -> dict:
        """Deterministic policy on the validation bank; keeps the best policy as ``policy_best.pt``."""
        score, metrics = validation_score(self.cfg, self.actor, VALIDATION_BANK_SEED)
        if self.best_score is None or tuple(score) > tuple(self.best_score):
            self.best_score = score
            self.save_policy("policy_best.pt")
        return metrics

    def save_policy(self, name: str = "policy.pt") -> Path:
        return save_policy_file(self.run_dir / name, self.cfg, self.actor, self.critic, self.commit,
                                self.frames, self.updates)

    # -- the loop ----------------------------------------------------------------------------
    def log_scalars(self, metrics: dict) -> None:
        if self.logger is not None:
            for key, value in metrics.items():
                self.logger.log_scalar(key, value, step=self.frames)

    def train(self) -> dict:
        cfg = self.cfg
        total = cfg.collector.total_frames
        collector = make_collector(cfg, self.env, self.explorer, total_frames=max(total - self.frames, 1))
        if cfg.collector.num_workers > 0:
            collector.update_policy_weights_(self.explorer)   # workers start from the trainer's weights
        next_checkpoint = (self.frames // cfg.checkpoint_every + 1) * cfg.checkpoint_every
        every_val = cfg.eval.every_frames
        next_val = (self.frames // every_val + 1) * every_val if every_val > 0 else None
        bar = tqdm(total=total, initial=self.frames, unit="frame", dynamic_ncols=True, file=sys.stderr,
                   disable=None)
        t0, frames0 = time.perf_counter(), self.frames
        for batch in collector:
            if self.frames >= total:
                break
            check_finite(batch)
            metrics = {"reward": float(batch["next", "reward"].mean()),
                       "distance": float(batch["next", "distance"].mean())}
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
            if self.frames >= cfg.collector.init_random_frames and len(self.buffer) >= cfg.optim.batch_size:
                metrics.update(self.update())
                if cfg.collector.num_workers > 0:
                    collector.update_policy_weights_()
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
            if self.frames >= next_checkpoint:
                self.save_checkpoint()
                next_checkpoint += cfg.checkpoint_every
        bar.close()
        collector.shutdown()
        self.save_checkpoint()
        self.save_policy()
        return {"frames": self.frames, "updates": self.updates, "wall_s": time.perf_counter() - t0}


def train(recipe: str = "E2", overrides=(), log=print) -> dict:
    """Train from a recipe (or resume a run with ``resume=<run dir>``), then evaluate."""
    cfg = load_config(recipe, [o for o in overrides if not o.startswith("resume=")])
    resume = next((o.split("=", 1)[1] for o in overrides if o.startswith("resume=")), "") or cfg.resume
    ckpt = None
    if resume:
        run_dir = Path(resume)
        ckpt = load_checked(run_dir / "checkpoints" / "latest.pt", TRAINING_FORMAT,
                            required=("config", "loss", "buffer", "frames"))
        cfg = saved_config(ckpt["config"])
        log(f"resuming {run_dir} at {ckpt['frames']} frames, {ckpt['updates']} updates")
    else:
        run_dir = new_run_dir(cfg)
        OmegaConf.save(cfg, run_dir / "config.yaml")
    if cfg.loss.algorithm == "apg":
        return _train_apg(cfg, run_dir, ckpt, log)
    trainer = Trainer(cfg, run_dir, log=log)
    if ckpt is not None:
        trainer.load_state_dict(ckpt)
    elif trainer.logger is not None and hasattr(trainer.logger, "log_hparams"):
        trainer.logger.log_hparams(OmegaConf.to_container(cfg))
    stats = trainer.train()
    log(f"trained {stats['frames']} frames, {stats['updates']} updates in {stats['wall_s']:.0f} s; "
        f"policy in {run_dir / 'policy.pt'}")
    if cfg.apg.finetune:
        return _finetune_apg(cfg, trainer, run_dir, stats, log)
    result = evaluate_run(cfg, trainer.actor, run_dir, stats, log)
    trainer.log_scalars({"eval/success_rate": result["success_rate"],
                         "eval/final_distance": sum(result["final_distance"]) / result["n"]})
    return result


def evaluate_run(cfg: DictConfig, actor, run_dir: Path, stats: dict, log, extra=None) -> dict:
    """The end of a run: the final and the best validated policy on the evaluation bank, in ``eval.json``
    (with ``extra`` merged in)."""
    result = {**evaluate_policy(cfg, actor), **(extra or {})}
    result.update(frames=stats["frames"], updates=stats["updates"], train_wall_s=stats["wall_s"],
                  run_dir=str(run_dir), policy="policy.pt")
    best = run_dir / "policy_best.pt"
    if best.exists():
        best_result = evaluate_policy(cfg, load_policy(best)[1])
        log(f"final policy: {result['successes']}/{result['n']}; best validated policy: "
            f"{best_result['successes']}/{best_result['n']}")
        result["best_validated"] = best_result
    (run_dir / "eval.json").write_text(json.dumps(result, indent=1))
    return result


def _finetune_apg(cfg: DictConfig, trainer, run_dir: Path, stats: dict, log) -> dict:
    """``apg.finetune=true``: the final DDPG/TD3 actor fine-tuned through the differentiable closed
    loop by :class:`~ks_torchrl.agents.apg.APGTrainer` (``apg.*``). The DDPG policies are kept as
    ``policy_ddpg.pt`` and ``policy_ddpg_best.pt``, the final one evaluated (``eval.json["ddpg"]``);
    ``policy.pt`` is the fine-tuned actor and ``policy_best.pt`` the best on the validation bank
    of the DDPG actor and the fine-tuning's validations."""
    from .agents.apg import APGTrainer

    ddpg = evaluate_policy(cfg, trainer.actor)
    ddpg.update(frames=stats["frames"], updates=stats["updates"], train_wall_s=stats["wall_s"],
                policy="policy_ddpg.pt")
    log(f"DDPG policy before fine-tuning: {ddpg['successes']}/{ddpg['n']} within "
        f"{cfg.eval.success_within:g}; fine-tuning by APG for {cfg.apg.iterations} iterations")
    for name in ("policy", "policy_best"):
        kept = run_dir / f"{name.replace('policy', 'policy_ddpg')}.pt"
        if (run_dir / f"{name}.pt").exists() and not kept.exists():   # a resumed run keeps the first ones
            (run_dir / f"{name}.pt").replace(kept)
    apg = APGTrainer(cfg, run_dir, log=log)
    apg.load_weights(trainer.actor.state_dict(), trainer.critic.state_dict(), "the DDPG run")
    if cfg.apg.validate_every > 0:   # the fine-tuned best starts as the DDPG policy: never worse than it
        apg.validate()
    apg_stats = apg.train()
    log(f"fine-tuned {apg_stats['iterations']} APG iterations in {apg_stats['wall_s']:.0f} s; "
        f"policy in {run_dir / 'policy.pt'}")
    total = {**stats, "wall_s": stats["wall_s"] + apg_stats["wall_s"]}
    result = evaluate_run(cfg, apg.actor, run_dir, total, log, extra={"ddpg": ddpg,
                                                                         "apg_iterations": apg_stats["iterations"],
                                                                         "apg_wall_s": apg_stats["wall_s"]})
    trainer.log_scalars({"eval/success_rate": result["success_rate"], "eval/ddpg_success_rate": ddpg["success_rate"]})
    return result


def _train_apg(cfg: DictConfig, run_dir: Path, ckpt, log) -> dict:
    """``loss.algorithm=apg``: :class:`~ks_torchrl.agents.apg.APGTrainer`, then the same evaluation."""
    from .agents.apg import APGTrainer

    if ckpt is not None:
        raise CheckpointError("loss.algorithm=apg runs do not resume (they keep no training checkpoint)")
    trainer = APGTrainer(cfg, run_dir, log=log)
    stats = trainer.train()
    log(f"trained {stats['iterations']} APG iterations in {stats['wall_s']:.0f} s; policy in {run_dir / 'policy.pt'}")
    return evaluate_run(cfg, trainer.actor, run_dir, stats, log)
