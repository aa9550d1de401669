"""The env of a recipe: its system's TorchRL env with the observation pipeline, and the banks of starts.

:func:`make_env` is what the trainers, the evaluation, the optimiser and the benchmarks build
their envs with; ``cfg`` is a recipe (:mod:`ks_torchrl.pipeline.config`), read as a mapping.
"""
from __future__ import annotations

import torch
from omegaconf import DictConfig
from torchrl.data import Unbounded
from torchrl.envs import (CatFrames, Compose, DoubleToFloat, FlattenObservation, InitTracker, RewardSum, StepCounter,
                          TensorDictPrimer, TransformedEnv)

from ..plant.initial import Mixture, PerturbedState
from ..plant.rewards import REWARDS, WithActionCost, WithDistanceCost
from ..transforms import ActuatorAgents, ObservationDelay, SensorNoise
from .systems import get_system, plane_options, size_changes

#: Seeds of the attractor banks: training, evaluation and validation (model selection during
#: training) draw from disjoint runs; the fresh bank is used by none of them (a check outside every bank).
TRAIN_BANK_SEED, EVAL_BANK_SEED, VALIDATION_BANK_SEED, FRESH_BANK_SEED = 0, 1, 2, 3


def make_env(cfg: DictConfig, *, batch: int | None = None, train: bool = True, initial=None,
             horizon: int | None = None, seed: int | None = None, include_state: bool | None = None,
             divergence_threshold: float | None = None, bank_seed: int | None = None) -> TransformedEnv:
    """The env of the recipe's system (``env.system``, see :mod:`ks_torchrl.envs.systems`) with its
    observation pipeline (noise, delay, history) and trackers.

    ``batch`` plants (``env.num_envs`` by default) start from the training bank (``train``, with
    the recipe's share of starts near the target) or the evaluation bank, from ``bank_seed``'s
    bank, or from the sampler ``initial``; ``horizon``, ``seed`` and ``divergence_threshold``
    override the recipe's.

    Examples:
        The ``smoke`` recipe's policy reads the last 8 readings of the 4 sensors:

        >>> from ks_torchrl.pipeline.config import load_config
        >>> env = make_env(load_config("smoke"), batch=2)
        >>> env.rollout(3)["next", "observation"].shape
        torch.Size([2, 3, 32])
    """
    env_cfg = cfg.env
    scale = env_cfg.reward_scale
    reward = REWARDS[env_cfg.reward](scale)
    if env_cfg.action_cost > 0:
        reward = WithActionCost(reward, scale * env_cfg.action_cost)
    if env_cfg.distance_cost > 0:
        reward = WithDistanceCost(reward, scale * env_cfg.distance_cost)
    system = get_system(env_cfg.system)   # resolved once, handed to every helper below
    shape = system_options(cfg, system)
    if initial is None:
        if bank_seed is None:
            bank_seed = TRAIN_BANK_SEED if train else EVAL_BANK_SEED
        bank = system.initial_bank(bank_seed, env_cfg.scheme, **shape["grid"])
        initial = bank
        if train and env_cfg.near_target_fraction > 0:
            target = system.target_state(env_cfg.target, **shape["grid"])   # a box's (N_y, N_x): smooth in both
            near = PerturbedState(target if system.plane else target.reshape(-1), amplitude=env_cfg.near_target_rms,
                                  max_mode=8)
            initial = Mixture([bank, near], [1 - env_cfg.near_target_fraction, env_cfg.near_target_fraction])
    if include_state is None:
        include_state = ("state" in cfg.network.critic_keys or "fourier" in cfg.network.critic_keys
                         or cfg.network.actor_key == "state"
                         or (local_policy(cfg) and cfg.network.local_critic == "state"))
    # solver options reach the env only when set, so registered envs without them keep working
    solver_options = {k: env_cfg[k] for k, default in (("solver_backend", "fft"), ("compile_solver", False),
                                                            ("compile_gradient", False))
                      if env_cfg[k] != default}
    local = local_policy(cfg)   # one agent per actuator: the cells' distances too
    if local:
        solver_options["local_distance"] = True
    base = system.env_class(
        target=env_cfg.target, batch_size=(batch or env_cfg.num_envs,), device=env_cfg.device, scheme=env_cfg.scheme,
        dtype=getattr(torch, env_cfg.dtype), control_interval=env_cfg.control_interval, horizon=horizon or env_cfg.horizon,
        initial=initial, reward=reward, actuator_normalisation=env_cfg.actuator_normalisation,
        action_bound=env_cfg.action_bound, include_state=include_state,
        divergence_threshold=env_cfg.divergence_threshold if divergence_threshold is None else divergence_threshold,
        divergence_penalty=env_cfg.divergence_penalty, **solver_options, **shape["env"])
    if env_cfg.solver_gradient != "adjoint":   # the solver's own switch (SpectralSolver.gradient)
        base.plant.solver.gradient = env_cfg.solver_gradient
    transforms = [InitTracker(), StepCounter(), RewardSum()]
    if include_state and env_cfg.dtype == "float64":
        transforms.append(DoubleToFloat(in_keys=["state"]))  # networks are float32
    if include_state and len(base.plant.state_shape) > 1:   # a box: the networks read the state as one vector
        transforms.append(FlattenObservation(-len(base.plant.state_shape), -1, in_keys=["state"]))
    if env_cfg.sensor_noise > 0:
        transforms.append(SensorNoise(env_cfg.sensor_noise, seed=cfg.seed + 1000 + (0 if train else 1)))
    if env_cfg.observation_delay > 0:
        transforms.append(ObservationDelay(env_cfg.observation_delay))
    if env_cfg.frame_stack > 1:
        transforms.append(CatFrames(env_cfg.frame_stack, dim=-1, in_keys=["observation"], out_keys=["observation"]))
    if cfg.network.memory != "none":   # a recurrent actor's memory (the primer of agents.networks.MemoryActor)
        transforms.append(memory_primer(cfg.network.memory_size))
    if local:   # after the history: each agent's window over every frame
        transforms.append(ActuatorAgents.for_plant(base.plant, cfg.network.local_window, max(1, env_cfg.frame_stack),
                                                   reward=reward, divergence_penalty=env_cfg.divergence_penalty,
                                                   setpoint=cfg.network.local_setpoint))
    env = TransformedEnv(base, Compose(*transforms))
    env.set_seed(cfg.seed if seed is None else seed)
    return env


def local_policy(cfg: DictConfig) -> bool:
    """Whether the recipe's actor is the local one (``network.actor=local``: one agent per actuator)."""
    return cfg.network.actor == "local"


def size_options(cfg: DictConfig) -> dict:
    """The recipe's size keys (:data:`~ks_torchrl.envs.systems.SIZE_KEYS`) that differ from the
    paper's plant: what reaches a ``sized`` system's env class (a recipe that sets one for an
    unsized system is refused when it is loaded: :func:`~ks_torchrl.pipeline.size.check_size`).

    Examples:
        >>> from ks_torchrl.pipeline.config import load_config
        >>> size_options(load_config("smoke", ["env.L=88", "env.N=256", "env.target=E0"]))
        {'L': 88.0, 'N': 256}
    """
    return size_changes(cfg.env)


def system_options(cfg: DictConfig, system=None) -> dict:
    """What the recipe's system takes beyond the common keys: ``"env"``, the keyword arguments of its
    env class (the size keys a sized system's recipe changes, or every plane key of a plane system),
    and ``"grid"``, those its ``target_state`` and ``initial_bank`` take (``L``, ``N``; the plane keys)."""
    system = get_system(cfg.env.system) if system is None else system
    if system.plane:
        options = plane_options(cfg.env)
        return {"env": options, "grid": options}
    options = size_options(cfg)
    return {"env": options, "grid": {k: v for k, v in options.items() if k in ("L", "N")}}


def target_state(cfg: DictConfig, system=None):
    """The state of the recipe's target on its plant (``env.target`` at ``env.L``, ``env.N``; in a
    box at its plane keys): ``(N,)`` on a line, ``(N_y, N_x)`` in a box."""
    system = get_system(cfg.env.system) if system is None else system
    return system.target_state(cfg.env.target, **system_options(cfg, system)["grid"])


def initial_bank(cfg: DictConfig, seed: int, system=None):
    """The recipe's bank of starts of the split ``seed`` (0 training, 1 evaluation, 2 validation, 3 fresh)."""
    system = get_system(cfg.env.system) if system is None else system
    return system.initial_bank(seed, cfg.env.scheme, **system_options(cfg, system)["grid"])


def memory_primer(size: int) -> TensorDictPrimer:
    """The env's transform that declares a recurrent actor's memory ``"recurrent_state"`` ``(1, size)``,
    zero at each reset: the primer of TorchRL's ``GRUModule.make_tensordict_primer``, built from the
    recipe so that every env that runs the policy (collector workers included) has it."""
    return TensorDictPrimer({"recurrent_state": Unbounded(shape=(1, int(size)))}, expand_specs=True)


#: Attractor banks a policy can be evaluated on (``ks-torchrl evaluate bank=``): the evaluation bank
#: (the reported figures), the validation bank (model and recipe selection) and a fresh bank that no
#: training, validation or evaluation run draws from.
BANKS = {"evaluation": EVAL_BANK_SEED, "validation": VALIDATION_BANK_SEED, "fresh": FRESH_BANK_SEED}


def bank_seed_of(name: str) -> int:
    """Seed of the attractor bank called ``name`` (a key of :data:`BANKS`).

    Examples:
        >>> bank_seed_of("evaluation"), bank_seed_of("fresh")
        (1, 3)
    """
    if name not in BANKS:
        raise ValueError(f"unknown bank {name!r}; valid banks: {', '.join(BANKS)}")
    return BANKS[name]


__all__ = ["BANKS", "EVAL_BANK_SEED", "FRESH_BANK_SEED", "TRAIN_BANK_SEED", "VALIDATION_BANK_SEED", "bank_seed_of",
           "initial_bank", "local_policy", "make_env", "memory_primer", "size_options", "system_options", "target_state"]
