"""The control problems the training pipeline knows by name (``env.system`` in a recipe).

A :class:`System` tells :func:`ks_torchrl.envs.make_env` how to build one problem: its
env class (a :class:`SpectralPDEEnv` subclass taking the keyword arguments ``target``,
``batch_size``, ``device``, ``scheme``, ``dtype``, ``control_interval``, ``horizon``, ``initial``,
``reward``, ``actuator_normalisation``, ``action_bound``, ``include_state``,
``divergence_threshold`` and ``divergence_penalty``), its target names, the state of a target, and the initial-condition bank of
a split (seed 0 training, 1 evaluation, 2 validation). :func:`register_system` adds a new one,
so a recipe with ``env.system=<name>`` trains it with no other change.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

from . import burgers
from ..plant.initial import AttractorBank, InitialCondition
from .ks import KuramotoSivashinskyEnv, resolve_target

@dataclass(frozen=True)
class System:
    env_class: type
    targets: tuple
    target_state: Callable[[str], torch.Tensor]
    initial_bank: Callable[[int, str], InitialCondition]   # (seed, scheme) -> sampler


SYSTEMS: dict[str, System] = {
    "ks": System(KuramotoSivashinskyEnv, ("E1", "E2", "E3"), lambda name: resolve_target(name, 22.0, 64),
                 lambda seed, scheme: AttractorBank(dt=0.05, scheme=scheme, seed=seed)),
    "burgers": System(burgers.BurgersEnv, burgers.TARGETS, lambda name: torch.zeros(64, dtype=torch.float64),
                      lambda seed, scheme: burgers.settled_states(seed, scheme)),
}


def register_system(name: str, system: System) -> None:
    """Make ``env.system=name`` available to recipes (replaces an existing entry of that name)."""
    if not isinstance(system, System):
        raise TypeError(f"expected a System, got {type(system).__name__}")
    SYSTEMS[name] = system


def get_system(name: str) -> System:
    if name not in SYSTEMS:
        raise ValueError(f"unknown system {name!r}; valid systems: {', '.join(sorted(SYSTEMS))}")
    return SYSTEMS[name]


__all__ = ["SYSTEMS", "System", "get_system", "register_system"]
