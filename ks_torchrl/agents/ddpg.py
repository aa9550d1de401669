"""DDPG (and TD3) assembled from TorchRL parts: each ``make_*`` builds one piece from the recipe.

Following TorchRL's sota-implementations, a user swaps one part by replacing one function.
"""
from __future__ import annotations

import functools

import torch
from omegaconf import DictConfig
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer, TensorDictReplayBuffer
from torchrl.envs import CatFrames, Compose, DoubleToFloat, InitTracker, RewardSum, StepCounter, TransformedEnv
from torchrl.modules import OrnsteinUhlenbeckProcessModule
from torchrl.objectives import DDPGLoss, SoftUpdate, TD3Loss, ValueEstimators

from ..envs import Mixture, PerturbedState, get_system
from ..envs.rewards import REWARDS, WithActionCost, WithDistanceCost
from ..transforms import ObservationDelay, ReflectionAugmentation, SensorNoise
from .networks import make_actor, make_critic
from .param_noise import ParameterNoiseActor

#: Seeds of the attractor banks: training, evaluation and validation (model selection during
#: training) draw from disjoint runs; the fresh bank is used by none of them (a check outside every bank).
TRAIN_BANK_SEED, EVAL_BANK_SEED, VALIDATION_BANK_SEED, FRESH_BANK_SEED = 0, 1, 2, 3


def make_env(cfg: DictConfig, *, batch: int | None = None, train: bool = True, initial=None,
             horizon: int | None = None, seed: int | None = None, include_state: bool | None = None,
             divergence_threshold: float | None = None, bank_seed: int | None = None) -> TransformedEnv:
    """The env of the recipe's system (``env.system``, see :mod:`ks_torchrl.envs.systems`) with its
    observation pipeline (noise, delay, history) and trackers."""
    e = cfg.env
    scale = e.reward_scale
    reward = REWARDS[e.reward](scale)
    if e.action_cost > 0:
        reward = WithActionCost(reward, scale * e.action_cost)
    if e.distance_cost > 0:
        reward = WithDistanceCost(reward, scale * e.distance_cost)
    system = get_system(e.system)
    if initial is None:
        if bank_seed is None:
            bank_seed = TRAIN_BANK_SEED if train else EVAL_BANK_SEED
        bank = system.initial_bank(bank_seed, e.scheme)
        initial = bank
        if train and e.near_target_fraction > 0:
            near = PerturbedState(system.target_state(e.target), amplitude=e.near_target_rms, max_mode=8)
            initial = Mixture([bank, near], [1 - e.near_target_fraction, e.near_target_fraction])
    if include_state is None:
        include_state = ("state" in cfg.network.critic_keys or "fourier" in cfg.network.critic_keys
                         or cfg.network.actor_key == "state")
    # solver options reach the env only when set, so registered envs without them keep working
    solver_options = {k: e[k] for k, default in (("solver_backend", "fft"), ("compile_solver", False))
                      if e[k] != default}
    base = system.env_class(
        target=e.target, batch_size=(batch or e.num_envs,), device=e.device, scheme=e.scheme,
        dtype=getattr(torch, e.dtype), control_interval=e.control_interval, horizon=horizon or e.horizon,
        initial=initial, reward=reward, actuator_normalisation=e.actuator_normalisation,
        action_bound=e.action_bound, include_state=include_state,
        divergence_threshold=e.divergence_threshold if divergence_threshold is None else divergence_threshold,
        divergence_penalty=e.divergence_penalty, **solver_options)
    transforms = [InitTracker(), StepCounter(), RewardSum()]
    if include_state and e.dtype == "float64":
        transforms.append(DoubleToFloat(in_keys=["state"]))  # networks are float32
    if e.sensor_noise > 0:
        transforms.append(SensorNoise(e.sensor_noise, seed=cfg.seed + 1000 + (0 if train else 1)))
    if e.observation_delay > 0:
        transforms.append(ObservationDelay(e.observation_delay))
    if e.frame_stack > 1:
        transforms.append(CatFrames(e.frame_stack, dim=-1, in_keys=["observation"], out_keys=["observation"]))
    env = TransformedEnv(base, Compose(*transforms))
    env.set_seed(cfg.seed if seed is None else seed)
    return env


def observation_size(cfg: DictConfig, env) -> int:
    """Inputs of the actor: the sensor history, or the full state with ``network.actor_key=state``."""
    return env.observation_spec[cfg.network.actor_key].shape[-1]


def make_actor_critic(cfg: DictConfig, env):
    n_obs, n_act = observation_size(cfg, env), env.action_spec.shape[-1]
    net = cfg.network
    center = None
    if net.center_actor:   # the actor's input at the target: its sensors over the frame history, or the state
        base = env.base_env
        center = (base.target.float().cpu() if net.actor_key == "state"
                  else base.sensors(base.target).float().repeat(max(1, cfg.env.frame_stack)).cpu())
    actor = make_actor(n_obs, n_act, net.actor_hidden, net.actor_activations, cfg.env.action_bound,
                       in_keys=[net.actor_key], center=center)
    critic_in = sum(env.observation_spec[k].shape[-1] for k in net.critic_keys)
    critic = make_critic(critic_in, n_act, net.critic_hidden, net.critic_activations, in_keys=net.critic_keys)
    return actor.to(cfg.env.device), critic.to(cfg.env.device)


def make_exploration(cfg: DictConfig, actor, env):
    """Policy for collection: parameter noise (N1) on the actor, then OU action noise (N2)."""
    x = cfg.exploration
    modules = []
    if x.param_noise:
        modules.append(ParameterNoiseActor(
            actor.module, env.batch_size, in_key=cfg.network.actor_key, init_std=x.param_init_std,
            target_std=x.param_target_std, target_std_end=x.param_target_std_end, anneal_steps=x.param_anneal_batches,
            adapt_factor=x.param_adapt_factor, resample_every=x.param_resample_every, seed=cfg.seed))
    else:
        modules.append(actor)
    if x.ou_sigma > 0:
        modules.append(OrnsteinUhlenbeckProcessModule(
            spec=env.action_spec.clone(), sigma=x.ou_sigma, theta=x.ou_theta, dt=1.0,
            eps_init=1.0, eps_end=x.ou_sigma_end / x.ou_sigma, annealing_num_steps=max(1, x.ou_anneal_frames),
            is_init_key="is_init", safe=True))
    return TensorDictSequential(*modules)


def make_collector(cfg: DictConfig, env, policy, total_frames: int | None = None):
    """TorchRL's generic ``Collector``: over ``env`` in this process (``collector.num_workers = 0``),
    or on ``collector.backend`` ("process": local processes, "ray": a Ray cluster) with W =
    ``num_workers`` workers, each with its own env of ``num_envs / W`` plants (seeds
    ``seed + 1 + i``) and a copy of ``policy``; the workers step in sync. After each update call
    ``collector.update_policy_weights_()``."""
    c = cfg.collector
    total = total_frames if total_frames is not None else c.total_frames
    if c.num_workers == 0:
        return Collector(env, policy, frames_per_batch=c.frames_per_batch, total_frames=total,
                         device=cfg.env.device, reset_at_each_iter=False)
    w = c.num_workers
    make = [functools.partial(make_env, cfg, batch=cfg.env.num_envs // w, seed=cfg.seed + 1 + i) for i in range(w)]
    options = ({"ray_init_config": dict(c.ray_init) or None, "remote_configs": {"num_cpus": c.ray_cpus_per_worker}}
               if c.backend == "ray" else {"cat_results": "stack"})
    return Collector(make, policy, backend=c.backend, num_collectors=w, sync=True, backend_options=options,
                     frames_per_batch=c.frames_per_batch, total_frames=total, device=cfg.env.device,
                     reset_at_each_iter=False)


def buffer_capacity(cfg: DictConfig) -> int:
    """Rows of the replay buffer: ``buffer.size``, capped at ``collector.total_frames`` (a run
    never stores more rows than it collects, so a larger buffer would only be empty memory)."""
    return max(1, min(cfg.buffer.size, cfg.collector.total_frames))


def make_buffer(cfg: DictConfig):
    b = cfg.buffer
    storage = LazyTensorStorage(buffer_capacity(cfg), device=cfg.env.device)
    # buffer.reflect: a share of every sample mirrored by the plant's symmetry (drawn from its own generator)
    transform = ReflectionAugmentation(p=b.reflect, seed=cfg.seed + 4321) if b.reflect > 0 else None
    if b.prioritized:
        return TensorDictPrioritizedReplayBuffer(alpha=b.alpha, beta=b.beta, storage=storage, transform=transform,
                                                 batch_size=cfg.optim.batch_size, priority_key="td_error")
    return TensorDictReplayBuffer(storage=storage, batch_size=cfg.optim.batch_size, transform=transform)


class ForeachSoftUpdate(SoftUpdate):
    r"""TorchRL's :class:`~torchrl.objectives.SoftUpdate` with the update of all parameters in one
    ``torch._foreach_lerp_`` call: :math:`\theta' \leftarrow \theta' + \tau(\theta - \theta')`.

    Same pairs of parameters, same rule, same state dict; ``SoftUpdate.step`` loops in Python
    over the parameters (one ``lerp_`` and a TensorDict look-up each), which measured 404 us a
    step for the default networks against 25 us for this (``ks-torchrl bench train``, 2-core Xeon),
    more than a tenth of a whole update.
    """

    def _pairs(self):
        pairs = self.__dict__.get("_foreach_pairs")
        if pairs is None:
            keys = list(self._sources.keys(True, True))
            target = [self._targets.get(("target_" + k[0], *k[1:]) if isinstance(k, tuple) else "target_" + k)
                      for k in keys]
            pairs = self.__dict__["_foreach_pairs"] = ([self._sources.get(k) for k in keys], target)
        return pairs

    def step(self) -> None:
        if not self.initialized:
            raise RuntimeError(f"{type(self).__name__} must be initialized (init_()) before step()")
        sources, targets = self._pairs()
        with torch.no_grad():
            torch._foreach_lerp_(targets, sources, 1 - self.eps)


def stored_keys(loss, n_steps: int = 1) -> list:
    """The keys a replay-buffer row needs: what the loss and its value estimator read.

    ``("next", "action")`` is recomputed by the target actor and ``priority_weight`` is written
    by the prioritized sampler, so neither is stored; with ``n_steps > 1``, ``steps_to_next_obs``
    is kept for the n-step targets (the TD(0) estimator discounts by ``gamma ** steps_to_next_obs``).
    """
    keys = [k for k in loss.in_keys if k not in (("next", "action"), "priority_weight")]
    return keys + (["steps_to_next_obs"] if n_steps > 1 else [])


class _CarryKeys(TensorDictModuleBase):
    """``module`` that also lists ``extra`` among its in_keys (it reads only its own): a loss that
    selects the actor's inputs before calling it then keeps ``extra`` for the critic."""

    def __init__(self, module, extra):
        super().__init__()
        self.module = module
        self.in_keys = [*module.in_keys, *[k for k in extra if k not in module.in_keys]]
        self.out_keys = list(module.out_keys)

    def forward(self, tensordict):
        return self.module(tensordict)


class AsymmetricTD3Loss(TD3Loss):
    """TorchRL's :class:`~torchrl.objectives.TD3Loss` with a critic that sees more than the actor.

    ``TD3Loss`` selects only the actor's in_keys before the actor's pass (for the actor loss and
    for the target action at the next state) and hands that selection to the Q-networks, so a
    critic reading ``state`` besides ``observation`` (the asymmetric actor-critic of the
    recipes) gets no state; TorchRL's ``DDPGLoss`` keeps such keys (``value_exclusive_keys``).
    This subclass changes only that: the actor is wrapped so that its in_keys also list the
    critic's exclusive inputs, which then survive the selection. The actor's parameters, the
    clipped double-Q targets, the target-policy smoothing and the delayed actor are TD3Loss's
    own. The critic's parameters appear in the loss as ``qvalue_network_params``, the actor's as
    ``actor_network_params.module.*``.
    """

    def __init__(self, actor_network, qvalue_network, **kwargs):
        exclusive = [k for k in qvalue_network.in_keys if k not in actor_network.in_keys
                     and k not in actor_network.out_keys]
        super().__init__(_CarryKeys(actor_network, exclusive), qvalue_network, **kwargs)


def make_loss(cfg: DictConfig, actor, critic, env):
    lc = cfg.loss
    if lc.algorithm == "td3":
        loss = AsymmetricTD3Loss(actor, critic, action_spec=env.action_spec_unbatched, num_qvalue_nets=2,
                       policy_noise=lc.td3_policy_noise, noise_clip=lc.td3_noise_clip, loss_function=lc.loss_function)
    else:
        loss = DDPGLoss(actor, critic, loss_function=lc.loss_function, delay_actor=True, delay_value=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=lc.gamma)
    return loss, ForeachSoftUpdate(loss, tau=lc.tau)


def make_optimizer(cfg: DictConfig, loss) -> torch.optim.Optimizer:
    """One Adam with two parameter groups (actor, critic) and their own learning rates."""
    o = cfg.optim
    actor_params = list(loss.actor_network_params.flatten_keys().values(True, True))
    critic_key = "qvalue_network_params" if hasattr(loss, "qvalue_network_params") else "value_network_params"
    critic_params = list(getattr(loss, critic_key).flatten_keys().values(True, True))
    kwargs = {"capturable": True, "foreach": True} if cfg.cudagraphs and torch.cuda.is_available() \
        else _fast_adam_kwargs()   # a CUDA graph needs an optimizer whose step stays on the device
    return torch.optim.Adam([{"params": actor_params, "lr": o.actor_lr},
                             {"params": critic_params, "lr": o.critic_lr}], weight_decay=o.weight_decay,
                            **kwargs)


def make_logger(cfg: DictConfig, run_dir):
    from torchrl.record.loggers import CSVLogger

    backend = cfg.logger.backend
    if backend == "none":
        return None
    if backend == "csv":
        return CSVLogger(exp_name=cfg.name, log_dir=str(run_dir))
    if backend == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger
        return TensorboardLogger(exp_name=cfg.name, log_dir=str(run_dir))
    from torchrl.record.loggers import WandbLogger
    return WandbLogger(exp_name=cfg.name, offline=cfg.logger.wandb_mode != "online", save_dir=str(run_dir),
                       project=cfg.logger.project, mode=cfg.logger.wandb_mode)


def _fast_adam_kwargs() -> dict:
    """The fused Adam kernel (one kernel for all parameters, CPU and CUDA since torch 2.4)."""
    return {"fused": True}
