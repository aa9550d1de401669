"""DDPG (and TD3) assembled from TorchRL parts: each ``make_*`` builds one piece from the recipe.

Following TorchRL's sota-implementations, a user swaps one part by replacing one function.
"""
from __future__ import annotations

import functools
import multiprocessing
import os

import torch
from omegaconf import DictConfig
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictPrioritizedReplayBuffer, TensorDictReplayBuffer
from torchrl.modules import OrnsteinUhlenbeckProcessModule

from ..envs.make import local_policy, make_env
from ..transforms import ActuatorAgents, ReflectionAugmentation
from ..transforms.agents import GROUP
from .networks import MemoryActor, make_actor, make_critic, make_local_actor, make_local_critic
from .param_noise import ParameterNoiseActor
from .workers import watch_parent


def observation_size(cfg: DictConfig, env) -> int:
    """Inputs of the actor: the sensor history, or the full state with ``network.actor_key=state``."""
    return env.observation_spec[cfg.network.actor_key].shape[-1]


def make_actor_critic(cfg: DictConfig, env):
    net = cfg.network
    if local_policy(cfg):   # one agent per actuator, one actor and one critic shared by all
        spec = env.observation_spec[GROUP, "observation"]
        n_agents, n_in = spec.shape[-2], spec.shape[-1]
        n_state = env.observation_spec["state"].shape[-1] if net.local_critic == "state" else 0
        center = None
        if net.center_actor:   # each agent's input at the target's readings (over the frame history)
            agents = next(t for t in env.transform if isinstance(t, ActuatorAgents))
            base = env.base_env
            center = agents.agent_observation(base.sensors(base.target).float().cpu().repeat(agents.frames))
        actor = make_local_actor(n_agents, n_in, net.actor_hidden, net.actor_activations, cfg.env.action_bound,
                                 center=center)
        critic = make_local_critic(n_agents, n_in, net.critic_hidden, net.critic_activations, n_state)
        return actor.to(cfg.env.device), critic.to(cfg.env.device)
    n_obs, n_act = observation_size(cfg, env), env.action_spec.shape[-1]
    center = None
    if net.center_actor:   # the actor's input at the target: its sensors over the frame history, or the state
        base = env.base_env
        center = (base.target.float().cpu() if net.actor_key == "state"
                  else base.sensors(base.target).float().repeat(max(1, cfg.env.frame_stack)).cpu())
    if net.memory == "gru":
        actor = MemoryActor(n_obs, n_act, net.memory_size, net.actor_hidden, net.actor_activations,
                            cfg.env.action_bound, center=center, in_key=net.actor_key)
    else:
        actor = make_actor(n_obs, n_act, net.actor_hidden, net.actor_activations, cfg.env.action_bound,
                           in_keys=[net.actor_key], center=center)
    critic_in = sum(env.observation_spec[k].shape[-1] for k in net.critic_keys)
    critic = make_critic(critic_in, n_act, net.critic_hidden, net.critic_activations, in_keys=net.critic_keys)
    return actor.to(cfg.env.device), critic.to(cfg.env.device)


def make_exploration(cfg: DictConfig, actor, env):
    """Policy for collection: parameter noise (N1) on the actor, then OU action noise (N2).

    Find the parts by type (:func:`exploration_parts`), not by position."""
    noise = cfg.exploration
    modules = []
    if noise.param_noise:
        memory = isinstance(actor, MemoryActor)   # a memory actor: the memory as it is, its head perturbed
        if memory:
            modules.append(actor.features())
        net, key = (actor.head, actor.features_key) if memory else (actor.module, cfg.network.actor_key)
        modules.append(ParameterNoiseActor(
            net, env.batch_size, in_key=key, init_std=noise.param_init_std,
            target_std=noise.param_target_std, target_std_end=noise.param_target_std_end, anneal_steps=noise.param_anneal_batches,
            adapt_factor=noise.param_adapt_factor, resample_every=noise.param_resample_every, seed=cfg.seed))
    else:
        modules.append(actor)
    if noise.ou_sigma > 0:
        action_key = (GROUP, "action") if local_policy(cfg) else "action"   # a local policy: one noise per actuator
        modules.append(OrnsteinUhlenbeckProcessModule(
            spec=env.full_action_spec[action_key].clone(), action_key=action_key, sigma=noise.ou_sigma, theta=noise.ou_theta, dt=1.0,
            eps_init=1.0, eps_end=noise.ou_sigma_end / noise.ou_sigma, annealing_num_steps=max(1, noise.ou_anneal_frames),
            is_init_key="is_init", safe=True))
    return TensorDictSequential(*modules)


def exploration_parts(explorer) -> tuple:
    """``(parameter noise, OU noise)`` modules of :func:`make_exploration`'s policy, ``None`` where absent."""
    param = next((m for m in explorer if isinstance(m, ParameterNoiseActor)), None)
    ou = next((m for m in explorer if isinstance(m, OrnsteinUhlenbeckProcessModule)), None)
    return param, ou


def make_worker_env(cfg: DictConfig, batch: int, seed: int):
    """The env of one collector worker (:func:`~ks_torchrl.envs.make.make_env`), built in the
    worker's process, which from then on ends with its parent
    (:func:`~ks_torchrl.agents.workers.watch_parent`). The worker's global torch generator, which
    its copy of the policy's OU noise draws from, is seeded ``seed`` too (a spawned process starts
    it from the clock: two runs of one seed explored differently)."""
    watch_parent()
    torch.manual_seed(seed)
    return make_env(cfg, batch=batch, seed=seed)


def make_collector(cfg: DictConfig, env, policy, total_frames: int | None = None):
    """TorchRL's generic ``Collector``: over ``env`` in this process (``collector.num_workers = 0``),
    or on ``collector.backend`` ("process": local processes, started by ``collector.start_method``,
    which this sets as the global ``multiprocessing`` start method; "ray": a Ray cluster) with W =
    ``num_workers`` workers, each with its own env of ``num_envs / W`` plants (seeds
    ``seed + 1 + i``) and a copy of ``policy``; the workers step in sync. After each update call
    ``collector.update_policy_weights_()``."""
    col = cfg.collector
    total = total_frames if total_frames is not None else col.total_frames
    if col.num_workers == 0:
        return Collector(env, policy, frames_per_batch=col.frames_per_batch, total_frames=total,
                         device=cfg.env.device, reset_at_each_iter=False)
    workers = col.num_workers
    if col.backend == "process":
        # TorchRL's workers take the global start method where one is set (spawn otherwise): set the recipe's
        multiprocessing.set_start_method(col.start_method, force=True)
        if col.start_method == "forkserver":   # each worker forks from a server that has imported these once
            multiprocessing.set_forkserver_preload(["torch", "torchrl", "ks_torchrl.agents.ddpg"])
    make = [functools.partial(make_worker_env, cfg, batch=cfg.env.num_envs // workers, seed=cfg.seed + 1 + i)
            for i in range(workers)]
    if col.backend == "ray" and "address" not in col.ray_init:
        # the collector starts a Ray of its own: its workers at the learner's priority, not Ray's nice 15
        # (behind every other process of a busy machine: measured on 2 busy cores, 170 s for one
        # worker to start and 120 s more for the weight-sync rendezvous, against 20 s and 6 s at 0)
        os.environ.setdefault("RAY_worker_niceness", "0")
    options = ({"ray_init_config": dict(col.ray_init) or None, "remote_configs": {"num_cpus": col.ray_cpus_per_worker}}
               if col.backend == "ray" else {"cat_results": "stack"})
    return Collector(make, policy, backend=col.backend, num_collectors=workers, sync=True, backend_options=options,
                     frames_per_batch=col.frames_per_batch, total_frames=total, device=cfg.env.device,
                     reset_at_each_iter=False)


def buffer_capacity(cfg: DictConfig) -> int:
    """Rows of the replay buffer: ``buffer.size``, capped at ``collector.total_frames`` (a run
    never stores more rows than it collects, so a larger buffer would only be empty memory)."""
    return max(1, min(cfg.buffer.size, cfg.collector.total_frames))


class ResidentTensorStorage(LazyTensorStorage):
    """TorchRL's :class:`~torchrl.data.LazyTensorStorage` with its rows made resident when it is
    allocated (on the first write), not one page at a time as they are written.

    ``LazyTensorStorage`` allocates with ``torch.empty``, so the process's resident memory grows
    with the rows written (measured: +200 MB, +16 %, between the second and the last checkpoint
    of an E2_sensors run) and a run that lacks the memory fails hours in. Zeroing the storage once
    (0.1 s for 258 MB) makes the whole buffer resident at the start: memory stays flat, and a
    run without room fails at once.
    """

    def _init(self, data, *args, **kwargs) -> None:
        super()._init(data, *args, **kwargs)
        self._storage.apply_(lambda t: t.zero_())


#: The replay sampler's generator is seeded ``seed + BUFFER_SEED_OFFSET`` (its own stream).
BUFFER_SEED_OFFSET = 9173

#: The collector's id of the episode a row belongs to: what sequence replay slices by.
TRAJECTORY_KEY = ("collector", "traj_ids")


def make_buffer(cfg: DictConfig):
    """The replay buffer: TorchRL's prioritized or uniform one over single steps; with
    ``buffer.slice_len`` (a memory actor) its ``SliceSampler`` over sequences of that many steps of
    one episode (``optim.batch_size`` rows: ``batch_size / slice_len`` sequences). A batch of the
    collector is stored plant by plant, so a plant's steps of one batch are contiguous and a
    sequence never spans two plants or two episodes."""
    buf = cfg.buffer
    storage = ResidentTensorStorage(buffer_capacity(cfg), device=cfg.env.device)
    # buffer.reflect: a share of every sample mirrored by the plant's symmetry (drawn from its own generator)
    transform = ReflectionAugmentation(p=buf.reflect, seed=cfg.seed + 4321) if buf.reflect > 0 else None
    # the sampler's own generator: without one TorchRL's prioritized sampler draws from numpy's global
    # generator, which nothing seeds (two runs of one seed sampled different rows)
    generator = torch.Generator().manual_seed(cfg.seed + BUFFER_SEED_OFFSET)
    if buf.slice_len:   # sequences of one plant's episode: the collector's trajectory ids tell them apart
        sampler = SliceSampler(slice_len=buf.slice_len, traj_key=TRAJECTORY_KEY, strict_length=True)
        return TensorDictReplayBuffer(storage=storage, sampler=sampler, batch_size=cfg.optim.batch_size,
                                      generator=generator)
    if buf.prioritized:
        return TensorDictPrioritizedReplayBuffer(alpha=buf.alpha, beta=buf.beta, storage=storage, transform=transform,
                                                 batch_size=cfg.optim.batch_size, priority_key="td_error",
                                                 generator=generator)
    return TensorDictReplayBuffer(storage=storage, batch_size=cfg.optim.batch_size, transform=transform,
                                  generator=generator)


def make_optimizer(cfg: DictConfig, loss) -> torch.optim.Optimizer:
    """One Adam with two parameter groups (actor, critic) and their own learning rates."""
    opt = cfg.optim
    actor_params = list(loss.actor_network_params.flatten_keys().values(True, True))
    critic_key = "qvalue_network_params" if hasattr(loss, "qvalue_network_params") else "value_network_params"
    critic_params = list(getattr(loss, critic_key).flatten_keys().values(True, True))
    kwargs = {"capturable": True, "foreach": True} if cfg.cudagraphs and torch.cuda.is_available() \
        else _fast_adam_kwargs()   # a CUDA graph needs an optimizer whose step stays on the device
    return torch.optim.Adam([{"params": actor_params, "lr": opt.actor_lr},
                             {"params": critic_params, "lr": opt.critic_lr}], weight_decay=opt.weight_decay,
                            **kwargs)


def _fast_adam_kwargs() -> dict:
    """The fused Adam kernel (one kernel for all parameters, CPU and CUDA since torch 2.4)."""
    return {"fused": True}
