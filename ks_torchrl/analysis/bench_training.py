"""Throughput of training: the model-based stages' iterations on each gradient path, the DDPG
update against plain torch, and collection against its worker processes (``ks-torchrl bench
stages``, ``train``; the collector half of ``scaling``).

The tables are :mod:`~ks_torchrl.analysis.bench`'s.
"""
from __future__ import annotations

import copy
import tempfile
import time

import numpy as np
import torch

from ..agents.apg import APG
from ..agents.ddpg import buffer_capacity, make_actor_critic, make_collector, make_exploration
from ..agents.mhe import MovingHorizonEstimator
from ..agents.mpc import MPC
from ..agents.shac import SHAC, make_value
from ..envs.make import initial_bank, make_env
from ..pipeline.config import load_config
from ..pipeline.stages import DDPGStage
from ..plant import closed_loop
from .timing import best_rate as _best_rate


#: The gradient paths of ``bench stages``: before the adjoint, and the recipes' default. Each is
#: set on the stage's solver through its public switches (``gradient``, ``compile_gradient``).
STAGE_PATHS = {"autograd": {"gradient": "autograd", "compile_gradient": False},
               "adjoint, compiled": {"gradient": "adjoint", "compile_gradient": True}}


def stage_times(paths=None, repeats: int = 3) -> list[dict]:
    """Seconds per iteration of each model-based stage, on each gradient path, side by side:
    an APG iteration of the E1_sensors and E3_sensors recipes (``apg.batch`` starts over ``apg.horizon`` with the
    recipe's actor in the loop), an iteration of the open-loop optimiser over 128 starts and
    20 time units (``ks-torchrl optimal``), and one MPC control step of the DAgger teacher's
    settings (``distill.mpc_iters`` iterations over ``distill.mpc_horizon``) for 128 starts, a
    SHAC iteration of the E1_sensors recipe (``shac.*``), and a moving-horizon estimator's update for 128
    starts with its window full (the output-feedback reference's estimator, beside its MPC step).
    ``stage_s`` is the stage's iterations at the recipe's settings times that figure (the APG
    stage's validations and the MPC's first plan not included). The first call (compilation) is
    left out."""
    rows = []
    for name, options in (paths or STAGE_PATHS).items():
        work = [_apg_stage("E1_sensors"), _apg_stage("E3_sensors"), *_shac_and_mhe_stages(), *_open_loop_stages()]
        for stage, plant, fn, iterations in work:
            for key, value in options.items():
                setattr(plant.solver, key, value)
            fn()   # warm-up: compilation
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                fn()
                times.append(time.perf_counter() - t0)
            per = float(np.median(times))
            rows.append({"stage": stage, "path": name, "seconds_per_iteration": per, "iterations": iterations,
                         "stage_s": per * iterations})
    return rows


def _recipe_parts(recipe: str):
    """The recipe's evaluation env (one plant) and its actor and critic, as the trainers build them."""
    cfg = load_config(recipe)
    env = make_env(cfg, batch=1, train=False)
    actor, critic = make_actor_critic(cfg, env)
    return cfg, env, actor.module, critic


def _apg_stage(recipe: str) -> tuple:
    """``(stage, plant, iteration, iterations)`` of an APG iteration of ``recipe``."""
    cfg, env, actor, _ = _recipe_parts(recipe)
    plant = env.base_env.plant
    apg = APG(plant, actor, horizon=cfg.apg.horizon, frames=cfg.env.frame_stack, objective=cfg.apg.objective, lr=1e-6)
    starts = _bank_starts(cfg, cfg.apg.batch)
    return f"APG iteration, {recipe}", plant, lambda: apg.step(starts), cfg.apg.iterations


def _shac_and_mhe_stages() -> list:
    """A SHAC iteration of E1_sensors and a moving-horizon estimator's update for 128 starts, its window full."""
    cfg, env, actor, critic = _recipe_parts("E1_sensors")
    plant, s = env.base_env.plant, cfg.shac
    shac = SHAC(plant, actor, make_value(critic, actor, cfg.network.actor_key), lambda n: _bank_starts(cfg, n),
                reward=env.base_env.reward_fn, horizon=s.horizon, batch=s.batch, frames=cfg.env.frame_stack,
                actor_lr=1e-6, value_updates=s.value_updates, value_batch=s.value_batch)
    mhe = MovingHorizonEstimator(plant, window=5.0, iters=30, candidates=_bank_starts(cfg, 256))
    state = _bank_starts(cfg, 128)
    zero = torch.zeros(128, plant.n_actuators, dtype=plant.dtype)
    mhe.update(plant.observe(state))
    for _ in range(mhe.window + 1):   # the window full: the estimator's steady cost
        state = plant.step(state, zero)
        mhe.update(plant.observe(state), zero)

    def mhe_update():
        nonlocal state
        state = plant.step(state, zero)
        mhe.update(plant.observe(state), zero)

    return [("SHAC iteration, E1_sensors (shac.* defaults)", plant, shac.step, s.iterations),
            ("MHE update (window 5, 30 iterations), 128 starts", plant, mhe_update, 100)]


def _open_loop_stages() -> list:
    """An iteration of the open-loop optimiser (128 starts, 20 time units) and an MPC control step
    of the DAgger teacher's settings for 128 starts, after its first plan."""
    cfg = load_config("E1")
    plant = make_env(cfg, batch=1, train=False).base_env.plant
    starts = _bank_starts(cfg, 128)
    theta = torch.zeros(128, int(20.0 / plant.control_dt + 0.5), plant.n_actuators, dtype=plant.dtype,
                        requires_grad=True)

    def optimiser_iteration():
        d = closed_loop(plant, starts, theta.shape[1], actions=plant.action_bound * torch.tanh(theta),
                        grad=True).distances[:, 1:]
        d.log().mean().backward()

    mpc = MPC(plant, horizon=cfg.distill.mpc_horizon, iters=cfg.distill.mpc_iters, first_iters=1)
    mpc.act(starts)
    return [("optimiser iteration, 128 starts", plant, optimiser_iteration, 400),
            ("MPC control step, 128 starts", plant, lambda: mpc.act(starts), 400)]


def _bank_starts(cfg, n: int) -> torch.Tensor:
    return initial_bank(cfg, 1).sample(
        n, torch.Generator().manual_seed(0))


def plain_ddpg_updates_per_s(cfg=None, buffer_size: int = 20000) -> float:
    """The same DDPG update in plain torch, the reference: the recipe's actor and critic modules
    (``nn.Module`` bodies of the TorchRL modules the trainer builds, target centring included),
    its batch and input sizes, uniform replay from preallocated tensors, one Adam, foreach soft
    update. No TensorDict, no loss module, no prioritized sampling."""
    cfg = cfg if cfg is not None else load_config("E2_sensors")
    torch.manual_seed(0)
    env = make_env(cfg, batch=1)
    actor_module, critic_module = make_actor_critic(cfg, env)
    actor, critic = actor_module.module, critic_module.module        # the nn.Modules inside
    n_obs = env.observation_spec[cfg.network.actor_key].shape[-1]
    n_critic = sum(env.observation_spec[k].shape[-1] for k in cfg.network.critic_keys)
    batch, gamma_n = cfg.optim.batch_size, cfg.loss.gamma ** cfg.loss.n_steps
    actor_t, critic_t = copy.deepcopy(actor), copy.deepcopy(critic)
    for p in list(actor_t.parameters()) + list(critic_t.parameters()):
        p.requires_grad_(False)
    opt = torch.optim.Adam([{"params": actor.parameters(), "lr": cfg.optim.actor_lr},
                            {"params": critic.parameters(), "lr": cfg.optim.critic_lr}], fused=True)
    obs, crit_in, act = torch.randn(buffer_size, n_obs), torch.randn(buffer_size, n_critic), 0.5 * torch.rand(buffer_size, 4)
    rew, nxt, nxt_crit = -torch.rand(buffer_size, 1), torch.randn(buffer_size, n_obs), torch.randn(buffer_size, n_critic)
    done = torch.zeros(buffer_size, 1)
    params, targets = list(actor.parameters()) + list(critic.parameters()), \
        list(actor_t.parameters()) + list(critic_t.parameters())
    critic_params = list(critic.parameters())

    def update():
        idx = torch.randint(0, buffer_size, (batch,))
        o, c, a, r, o2, c2, d = obs[idx], crit_in[idx], act[idx], rew[idx], nxt[idx], nxt_crit[idx], done[idx]
        with torch.no_grad():
            y = r + gamma_n * (1 - d) * critic_t(c2, actor_t(o2))
        critic_loss = (critic(c, a) - y).pow(2).mean()
        for p in critic_params:
            p.requires_grad_(False)
        actor_loss = -critic(c, actor(o)).mean()
        for p in critic_params:
            p.requires_grad_(True)
        opt.zero_grad(set_to_none=True)
        (critic_loss + actor_loss).backward()
        torch.nn.utils.clip_grad_norm_(params, cfg.optim.grad_clip)
        opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(targets, params, cfg.loss.tau)

    return _best_rate(update, 1, min_time=1.5)


def train_throughput(recipes=("E2_sensors", "paper", "E1_memory"), compile_modes=(False, True)) -> list[dict]:
    """Gradient updates/s of the trainer's update (prioritized sample, DDPGLoss, backward, clip,
    Adam, priority update, soft update) for each recipe's networks and batch, eager and compiled,
    against the plain-torch loop of the same networks (:func:`plain_ddpg_updates_per_s`), and env
    frames/s of its collection. A recipe with a memory actor (``E1_memory``: sequences of
    ``buffer.slice_len`` steps from TorchRL's ``SliceSampler``, the loss in recurrent mode) runs
    eager only, as its recipe does; its plain-torch figure is that of the feed-forward networks of
    the same widths, the loop without the memory."""
    rows = []
    for recipe in recipes:
        base = load_config(recipe)
        plain = plain_ddpg_updates_per_s(load_config(recipe, ["network.memory=none", "buffer.slice_len=0",
                                                              "buffer.burn_in=0"]) if base.network.memory != "none"
                                         else base)
        for compiled in (compile_modes if base.network.memory == "none" else (False,)):
            cfg = load_config(recipe, [f"compile={str(compiled).lower()}", "logger.backend=none",
                                       "optim.updates_per_batch=1", "collector.frames_per_batch=1600",
                                       "collector.total_frames=3200"])
            with tempfile.TemporaryDirectory() as tmp:
                trainer = DDPGStage(cfg, tmp)
                collector = make_collector(cfg, trainer.env, trainer.explorer, total_frames=3200)
                t0 = time.perf_counter()
                frames = 0
                for batch in collector:
                    stored = batch if trainer.n_step is None else trainer.n_step(batch)   # as the trainer stores it
                    trainer.buffer.extend(stored.reshape(-1).select(*trainer.stored_keys))
                    frames += batch.numel()
                collect_fps = frames / (time.perf_counter() - t0)
                collector.shutdown()
                for _ in range(20 if not compiled else 60):  # warm-up (compilation)
                    trainer.update()
                rate = _best_rate(trainer.update, 1, min_time=1.5)
                sample_rate = _best_rate(trainer.buffer.sample, 1, min_time=0.5)   # the sampler alone
            rows.append({"recipe": recipe, "compile": compiled, "updates_per_s": rate, "plain_updates_per_s": plain,
                         "torchrl_over_plain_time": plain / rate, "collect_frames_per_s": collect_fps,
                         "sample_ms": 1e3 / sample_rate,
                         "batch_size": cfg.optim.batch_size})
    return rows


#: ``bench size``: the domain lengths, and the grid and actuators of each (1.28 grid points and 0.4
#: actuators per unit length, as the L200 and L500 recipes; L = 22 is the L22_local recipe's plant).
SIZE_LENGTHS = (22.0, 50.0, 100.0, 200.0, 500.0)


def size_overrides(L: float) -> list:
    """The overrides of recipe ``L22_local`` that make its plant ``L`` units long (``bench size``)."""
    if L == 22.0:
        return []
    N = max(64, 2 * int(round(0.64 * L)))
    n = int(round(L / 2.5))
    return [f"env.L={L:g}", f"env.N={N}", f"env.n_actuators={n}", f"env.n_sensors={n}", "env.actuator_sigma=1.0",
            "env.sensor_sigma=1.0"]


def size_rows(lengths=SIZE_LENGTHS, batches=(1, 16, 64), n_steps: int = 20, frames: int = 640,
              min_time: float = 0.6) -> list[dict]:
    """How cost grows with the domain (``ks-torchrl bench size``): per length, the plant of the
    local task (:func:`size_overrides`; one agent per actuator, the shared actor of L22_local), its
    env frames/s and actuator-steps/s (frames times actuators) at each batch, the ddpg stage's
    updates/s of the shared local policy (eager, the recipe's batch of transitions), and the replay
    buffer's memory at the recipe's capacity (the bytes of one stored row times its rows). Each rate
    is timed over ``min_time`` seconds (the updates' over 5/3 of it)."""
    rows = []
    for L in lengths:
        cfg = load_config("L22_local", [*size_overrides(L), "compile=false", "logger.backend=none",
                                        "optim.updates_per_batch=1", f"collector.frames_per_batch={frames}",
                                        f"collector.total_frames={frames}", f"collector.init_random_frames={frames}"])
        row = {"L": L, "N": cfg.env.N, "actuators": cfg.env.n_actuators}
        for b in batches:
            env = make_env(cfg, batch=b)
            env.rollout(2)   # warm-up
            fps = _best_rate(lambda: env.rollout(n_steps), n_steps * b, min_time=min_time)
            row[f"frames_per_s_b{b}"], row[f"actuator_steps_per_s_b{b}"] = fps, fps * cfg.env.n_actuators
        with tempfile.TemporaryDirectory() as tmp:
            trainer = DDPGStage(cfg, tmp)
            collector = make_collector(cfg, trainer.env, trainer.explorer, total_frames=frames)
            for batch in collector:
                trainer.buffer.extend(batch.reshape(-1).select(*trainer.stored_keys))
            collector.shutdown()
            stored = trainer.buffer.storage[:1]
            row_bytes = sum(t.numel() * t.element_size() for t in stored.values(True, True))
            for _ in range(5):   # warm-up
                trainer.update()
            row["updates_per_s"] = _best_rate(trainer.update, 1, min_time=min_time * 5 / 3)
        capacity = buffer_capacity(load_config("L22_local", size_overrides(L)))
        row.update(row_bytes=row_bytes, buffer_rows=capacity, replay_gb=row_bytes * capacity / 1e9)
        rows.append(row)
    return rows


def collector_scaling(workers=(0, 1, 2), num_envs: int = 16, n_batches: int = 20) -> list[dict]:
    """Collection frames/s of the training pipeline's collector (actor + OU noise, recipe E2_sensors) against
    the number of env processes: 0 is TorchRL's ``Collector`` in this process, W > 0 its
    ``MultiSyncCollector`` with W workers of ``num_envs / W`` plants each."""

    rows = []
    for w in workers:
        cfg = load_config("E2_sensors", [f"collector.num_workers={w}", "exploration.param_noise=false",
                                 f"env.num_envs={num_envs}", f"collector.frames_per_batch={num_envs * 10}"])
        env = make_env(cfg, batch=num_envs // w if w else None)
        actor, _ = make_actor_critic(cfg, env)
        fpb = cfg.collector.frames_per_batch
        collector = make_collector(cfg, env, make_exploration(cfg, actor, env), total_frames=fpb * (n_batches + 3))
        it = iter(collector)
        for _ in range(3):                      # warm-up: process start, first resets
            next(it)
        t0 = time.perf_counter()
        for _ in range(n_batches):
            next(it)
        rate = fpb * n_batches / (time.perf_counter() - t0)
        collector.shutdown()
        rows.append({"workers": w, "collector": "MultiSyncCollector" if w else "Collector",
                     "plants": num_envs, "frames_per_s": rate})
    base = rows[0]["frames_per_s"]
    for r in rows:
        r["speedup"] = r["frames_per_s"] / base
    return rows


__all__ = ["STAGE_PATHS", "collector_scaling", "plain_ddpg_updates_per_s", "stage_times", "train_throughput"]
