r"""A second control problem, built only from the public API: Burgers' equation with a linear instability.

.. math:: v_t + v v_x = \nu v_{xx} + \mu (v - \bar v) + g, \qquad x \in [0, 2\pi) \text{ periodic}

The viscous Burgers equation of flow-control benchmarks plus a destabilising reaction term on
the fluctuation (the "reaction-Burgers" plant of the boundary-control literature). With the
defaults :math:`\nu = 0.1`, :math:`\mu = 0.35` the Fourier mode 1 grows
(:math:`\mu - \nu q^2 = 0.25`; mode 2 decays at -0.05), the nonlinear term carries its energy
to the damped modes, and every random state settles within about 30 time units on a steady
shock of RMS 0.573 (or one of its translates). The task: hold the unstable uniform state
:math:`v = 0` ("E0") with 4 Gaussian actuators and 4 point sensors, placed at the same fractions
of the period as in the KS problem.

The reaction acts on the fluctuation only (:math:`\lambda(0) = 0`), so the spatial mean is
conserved as in KS; with :math:`\mu \bar v` the mean would grow from round-off.
"""
from __future__ import annotations

import math

import torch

from ..solver import Burgers, GaussianActuators, PointSensors, SpectralSolver
from ..plant.initial import FixedState, InitialCondition, PerturbedState, SettledStates
from ..plant.rewards import resolve_reward
from ..plant import Plant
from .spectral import SpectralPDEEnv

TARGETS = ("E0",)


class ReactionBurgers(Burgers):
    r""":math:`v_t + v v_x = \nu v_{xx} + \mu (v - \bar v)`: linear symbol :math:`\mu - \nu q^2`, 0 at :math:`q = 0`."""

    def __init__(self, viscosity: float = 0.1, reaction: float = 0.35):
        super().__init__(viscosity)
        self.reaction = float(reaction)

    def linear_symbol(self, q):
        lam = self.reaction + super().linear_symbol(q)
        lam[0] = 0.0
        return lam


def burgers_solver(L: float = 2 * math.pi, N: int = 64, dt: float = 0.05, viscosity: float = 0.1,
                   reaction: float = 0.35, **kwargs) -> SpectralSolver:
    return SpectralSolver(pde=ReactionBurgers(viscosity, reaction), L=L, N=N, dt=dt, **kwargs)


class BurgersEnv(SpectralPDEEnv):
    """Stabilise :math:`v = 0` of the reaction-Burgers equation (module docstring) from 4 sensors.

    ``initial="settled"`` (default) draws from a bank of settled shock states
    (:class:`SettledStates`, ``initial_seed`` picks the runs); any
    :class:`InitialCondition` or state tensor also works.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = BurgersEnv(batch_size=[4])
        >>> check_env_specs(env)
        >>> env.rollout(3)["next", "distance"].shape
        torch.Size([4, 3, 1])
    """

    def __init__(self, target="E0", batch_size=(), device=None, L: float = 2 * math.pi, N: int = 64,
                 dt: float = 0.05, viscosity: float = 0.1, reaction: float = 0.35, scheme: str = "sirk3",
                 dtype=torch.float64, control_interval: int = 5, horizon: int = 400, initial="settled",
                 initial_seed: int = 0, reward="distance", actuator_sigma: float = 0.2,
                 actuator_normalisation: str = "std", action_bound: float = 0.5,
                 divergence_threshold: float = 10.0, divergence_penalty: float = -100.0,
                 out_of_range: str = "clip", include_state: bool = True, solver_backend: str = "fft",
                 compile_solver: bool = False, compile_gradient: bool = False):
        if target not in TARGETS:
            raise ValueError(f"unknown target {target!r}; valid targets: {', '.join(TARGETS)}")
        reward = resolve_reward(reward)
        solver = burgers_solver(L=L, N=N, dt=dt, viscosity=viscosity, reaction=reaction, scheme=scheme,
                                dtype=dtype, device=device, backend=solver_backend, compile=compile_solver,
                                compile_gradient=compile_gradient)
        if isinstance(initial, str):
            if initial != "settled":
                raise ValueError(f"unknown initial condition {initial!r}; valid: 'settled', a state tensor "
                                 "or an InitialCondition")
            initial = settled_states(initial_seed, scheme, L, N, dt, viscosity, reaction)
        elif not isinstance(initial, InitialCondition):
            initial = FixedState(initial)
        self.target_name = target
        plant = Plant(solver, GaussianActuators(solver.grid, sigma=actuator_sigma, normalisation=actuator_normalisation),
                      PointSensors(solver.grid), torch.zeros(N, dtype=torch.float64),
                      control_interval=control_interval, action_bound=action_bound)
        super().__init__(
            plant, initial=initial, reward=reward, horizon=horizon, divergence_threshold=divergence_threshold,
            divergence_penalty=divergence_penalty, out_of_range=out_of_range, include_state=include_state,
            batch_size=batch_size, device=solver.device)


_BANKS: dict = {}


def settled_states(seed: int = 0, scheme: str = "sirk3", L=2 * math.pi, N=64, dt=0.05, viscosity=0.1,
                   reaction=0.35) -> SettledStates:
    """The bank of settled shock states (cached per parameters in the process)."""
    key = (seed, scheme, L, N, dt, viscosity, reaction)
    if key not in _BANKS:
        solver = burgers_solver(L=L, N=N, dt=dt, viscosity=viscosity, reaction=reaction, scheme=scheme)
        _BANKS[key] = SettledStates(solver, seed=seed, t_transient=30.0, t_sample=60.0, every=5.0)
    return _BANKS[key]


__all__ = ["BurgersEnv", "PerturbedState", "ReactionBurgers", "TARGETS", "burgers_solver", "settled_states"]
