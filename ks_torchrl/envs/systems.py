"""The control problems the training pipeline knows by name (``env.system`` in a recipe).

A :class:`System` tells :func:`ks_torchrl.envs.make_env` how to build one problem: its
env class (a :class:`SpectralPDEEnv` subclass taking the keyword arguments ``target``,
``batch_size``, ``device``, ``scheme``, ``dtype``, ``control_interval``, ``horizon``, ``initial``,
``reward``, ``actuator_normalisation``, ``action_bound``, ``include_state``,
``divergence_threshold`` and ``divergence_penalty``), its target names, the state of a target, and the initial-condition bank of
a split (seed 0 training, 1 evaluation, 2 validation). :func:`register_system` adds a new one,
so a recipe with ``env.system=<name>`` trains it with no other change. A system marked ``sized``
also takes the recipe's size keys (:data:`SIZE_KEYS`: ``env.L``, ``env.N``, the actuator and sensor
layout) in its env class, and ``L=``, ``N=`` in its ``target_state`` and ``initial_bank``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

from . import burgers, kolmogorov
from ..plant.initial import AttractorBank, InitialCondition
from .ks import TARGETS, KuramotoSivashinskyEnv, resolve_target

@dataclass(frozen=True)
class System:
    """How :func:`~ks_torchrl.envs.make_env` builds one control problem (module docstring).

    Attributes:
        env_class: a :class:`~ks_torchrl.envs.SpectralPDEEnv` subclass taking the keyword
            arguments the module docstring lists.
        targets: the names a recipe's ``env.target`` may take.
        target_state: the state ``(N,)`` of a target, by name.
        initial_bank: the initial-condition sampler of a split, from its bank seed and the
            solver's scheme (``env.scheme``).
        sized: whether the env class takes the :data:`SIZE_KEYS` and the two callables ``L=`` and ``N=``.
        plane: whether the system is a flow in a box: its env class and its two callables take the
            :data:`PLANE_KEYS` (``Re``, ``forcing_wavenumber``, ``drag``, ``box``, ``grid``, the lattices, ``dt``).

    Examples:
        >>> ks = get_system("ks")
        >>> ks.env_class.__name__, ks.targets, ks.target_state("E2").shape, ks.target_state("E2", L=88.0, N=256).shape
        ('KuramotoSivashinskyEnv', ('E0', 'E1', 'E2', 'E3'), torch.Size([64]), torch.Size([256]))
    """

    env_class: type
    targets: tuple
    target_state: Callable[..., torch.Tensor]        # (name[, L=, N=]) -> state
    initial_bank: Callable[..., InitialCondition]    # (seed, scheme[, L=, N=]) -> sampler
    sized: bool = False
    plane: bool = False


#: The recipe's plane keys (``env.<key>``) and their defaults, Kolmogorov flow at Re = 40, n = 4 on
#: the 2 pi box, 64 x 64, an 8 x 8 lattice of actuators and one of sensors at them.
PLANE_KEYS = kolmogorov.PLANE_KEYS


def _kolmogorov_bank(seed, scheme, **plane):   # the bank does not depend on the sensors
    keys = ("Re", "forcing_wavenumber", "drag", "box", "grid", "dt")
    return kolmogorov.TurbulentStates(*(plane.get(k, PLANE_KEYS[k]) for k in keys), scheme=scheme, seed=seed,
                                      t_transient=plane.get("bank_transient", PLANE_KEYS["bank_transient"]),
                                      t_sample=plane.get("bank_sample", PLANE_KEYS["bank_sample"]))


#: The recipe's size keys (``env.<key>``) and their defaults, the paper's plant: what a ``sized``
#: system's env class takes (only those a recipe changes reach it).
SIZE_KEYS = {"L": 22.0, "N": 64, "n_actuators": 4, "actuator_sigma": 0.4, "actuator_gain": 1.0, "n_sensors": 4,
             "sensor_placement": "staggered", "sensor_sigma": 0.0}


SYSTEMS: dict[str, System] = {
    "ks": System(KuramotoSivashinskyEnv, TARGETS, lambda name, L=22.0, N=64: resolve_target(name, L, N),
                 lambda seed, scheme, L=22.0, N=64: AttractorBank(L=L, N=N, dt=0.05, scheme=scheme, seed=seed),
                 sized=True),
    "burgers": System(burgers.BurgersEnv, burgers.TARGETS, lambda name: torch.zeros(64, dtype=torch.float64),
                      lambda seed, scheme: burgers.settled_states(seed, scheme)),
    "kolmogorov": System(kolmogorov.KolmogorovEnv, kolmogorov.TARGETS,
                         lambda name, **plane: kolmogorov.laminar_state(**plane), _kolmogorov_bank, plane=True),
}


#: Size keys that a plane system takes too: ``env.sensor_sigma`` (> 0: Gaussian-averaged vorticity probes).
PLANE_SHARED = ("sensor_sigma",)


def plane_options(env) -> dict:
    """The plane keys of an ``env`` section (a mapping), as the env class takes them (every key, and
    the size keys it shares, :data:`PLANE_SHARED`)."""
    options = {k: (list(env[k]) if isinstance(default, list) else env[k]) for k, default in PLANE_KEYS.items()}
    return {**options, **{k: env.get(k, SIZE_KEYS[k]) for k in PLANE_SHARED}}


def plane_changes(env) -> dict:
    """The plane keys an ``env`` section sets to other than their defaults."""
    return {k: env[k] for k, default in PLANE_KEYS.items()
            if (list(env.get(k, default)) if isinstance(default, list) else env.get(k, default)) != default}


def size_changes(env) -> dict:
    """The size keys an ``env`` section (a mapping) sets to other than the paper's plant."""
    return {k: env[k] for k, default in SIZE_KEYS.items() if env.get(k, default) != default}


def register_system(name: str, system: System) -> None:
    """Make ``env.system=name`` available to recipes (replaces an existing entry of that name).

    Examples:
        The KS plant again, its episodes starting at RMS distance 0.1 from E2 instead of on the
        attractor, trained with ``env.system=ks_near_e2``:

        >>> from ks_torchrl.envs import make_env
        >>> from ks_torchrl.pipeline.config import load_config
        >>> from ks_torchrl.plant import PerturbedState
        >>> ks = get_system("ks")
        >>> near = lambda seed, scheme: PerturbedState(ks.target_state("E2"), amplitude=0.1, max_mode=8)
        >>> register_system("ks_near_e2", System(ks.env_class, ("E2",), ks.target_state, near))
        >>> env = make_env(load_config("smoke", ["env.system=ks_near_e2"]), batch=2)
        >>> env.reset()["distance"]
        tensor([[0.1000],
                [0.1000]])
        >>> del SYSTEMS["ks_near_e2"]
    """
    if not isinstance(system, System):
        raise TypeError(f"expected a System, got {type(system).__name__}")
    SYSTEMS[name] = system


def get_system(name: str) -> System:
    """The :class:`System` registered as ``name``; an unknown name is a ``ValueError`` listing the known ones."""
    if name not in SYSTEMS:
        raise ValueError(f"unknown system {name!r}; valid systems: {', '.join(sorted(SYSTEMS))}")
    return SYSTEMS[name]


__all__ = ["PLANE_KEYS", "SIZE_KEYS", "SYSTEMS", "plane_changes", "plane_options", "System", "get_system", "register_system", "size_changes"]
