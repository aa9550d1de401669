"""The Kuramoto-Sivashinsky control env of Bucci et al. (2019)."""
from __future__ import annotations

import torch

from ..solver import solutions
from ..solver import GaussianActuators, GaussianSensors, PointSensors, evenly_spaced, ks_solver
from ..plant.initial import AttractorBank, FixedState, InitialCondition, PerturbedState
from ..plant.rewards import resolve_reward
from ..plant import Plant
from .spectral import SpectralPDEEnv

TARGETS = ("E0", "E1", "E2", "E3")


def resolve_target(target, L: float, N: int) -> torch.Tensor:
    """A target by name or as a state tensor: ``E0`` (v = 0) at any ``L``; ``E1``-``E3`` (the
    shipped equilibria) at ``L = 22 m``, tiled ``m`` times (:func:`~ks_torchrl.solver.solutions.load`)."""
    if isinstance(target, str):
        if target not in TARGETS:
            raise ValueError(f"unknown target {target!r}; valid targets: {', '.join(TARGETS)} or a state tensor")
        if target == "E0":
            return torch.zeros(int(N), dtype=torch.float64)
        return torch.from_numpy(solutions.load(L, N)[target][0])
    return torch.as_tensor(target, dtype=torch.float64)


def resolve_initial(initial, L, N, dt, scheme, noise: float = 1e-4, seed: int = 0) -> InitialCondition:
    """``"attractor"`` (bank of chaotic states), a solution name (+ ``noise``), a state tensor or a sampler."""
    if isinstance(initial, InitialCondition):
        return initial
    if isinstance(initial, str):
        if initial == "attractor":
            return AttractorBank(L=L, N=N, dt=dt, scheme=scheme, seed=seed)
        names = ("E0", "E1", "E2", "E3")
        if initial in names:
            return PerturbedState(resolve_target(initial, L, N), amplitude=noise)
        raise ValueError(f"unknown initial condition {initial!r}; valid: 'attractor', {', '.join(names)}, "
                         "a state tensor or an InitialCondition")
    return FixedState(initial)


#: Where the sensors sit: between the actuators (the paper's layout) or at them (Peitz et al. 2024).
SENSOR_PLACEMENTS = ("staggered", "actuators")


def layout(L: float, n_actuators: int = 4, n_sensors: int = 4, sensor_placement: str = "staggered",
           actuator_positions=None, sensor_positions=None) -> tuple[list, list]:
    """The actuator and sensor positions of a plant: given ones as they are, otherwise
    ``n_actuators`` evenly spaced from 0 and ``n_sensors`` staggered between them (``L/8, 3L/8, ...``
    for 4) or at the actuators (``sensor_placement="actuators"``, as many sensors as actuators).

    Examples:
        >>> layout(22.0)
        ([0.0, 5.5, 11.0, 16.5], [2.75, 8.25, 13.75, 19.25])
        >>> layout(200.0, 80, 80, "actuators")[1][:3]
        [0.0, 2.5, 5.0]
    """
    if sensor_placement not in SENSOR_PLACEMENTS:
        raise ValueError(f"unknown sensor_placement {sensor_placement!r}; valid: {', '.join(SENSOR_PLACEMENTS)}")
    if actuator_positions is None:
        actuator_positions = evenly_spaced(L, n_actuators)
    if sensor_positions is None:
        if sensor_placement == "actuators":
            if n_sensors != len(actuator_positions):
                raise ValueError(f"sensors at the actuators: n_sensors={n_sensors!r} must equal the "
                                 f"{len(actuator_positions)} actuators")
            sensor_positions = list(actuator_positions)
        else:
            sensor_positions = evenly_spaced(L, n_sensors, 0.5)
    return list(actuator_positions), list(sensor_positions)


class KuramotoSivashinskyEnv(SpectralPDEEnv):
    r"""Steer the chaotic KS equation to an unstable equilibrium from 4 point sensors.

    Defaults are the paper's plant: :math:`L = 22`, :math:`N = 64`, :math:`\Delta t = 0.05` with
    its semi-implicit RK3 scheme, 4 Gaussian actuators at :math:`0, L/4, L/2, 3L/4`
    (:math:`\sigma = 0.4`, the paper's :math:`(2\pi\sigma)^{-1/2}` prefactor), amplitudes in
    :math:`[-0.5, 0.5]`, 4 sensors at :math:`L/8, 3L/8, 5L/8, 7L/8`; the mean of the forcing is
    removed (see :class:`~ks_torchrl.solver.SpectralSolver`).

    **Size.** ``L`` and ``N`` set the domain and grid; ``n_actuators`` evenly spaced actuators
    (shapes of width ``actuator_sigma``, times ``actuator_gain``) and ``n_sensors`` sensors,
    staggered between them or at them (``sensor_placement``), point values or, with
    ``sensor_sigma > 0``, Gaussian-weighted local averages (:func:`layout`); explicit
    ``actuator_positions`` / ``sensor_positions`` take precedence. The target ``E0`` exists at every
    ``L``, ``E1``-``E3`` at multiples of 22 (tiled).

    **Control interval.** The paper does not state how long an action is held. The default is 5
    solver steps, 0.25 time units: the fastest unstable eigenvalue of E1-E3 has growth rate
    0.14 and frequency 0.34 (period about 19), so 0.25 resolves the dynamics to be
    controlled with more than 20 decisions per period and 4 per e-folding of the fastest
    transient the policy must react to, while a 100-time-unit episode stays 400 decisions long
    (with 1 step, 0.05, it would be 2000 and the discount horizon of gamma = 0.99 would span only
    5 time units). Recipes change it with ``control_interval``.

    **Solver.** ``solver_backend="dense"`` steps with dense matrices instead of FFTs and
    ``compile_solver=True`` compiles blocks of steps (a CUDA graph on CUDA);
    ``compile_gradient=True`` compiles the adjoint sweeps that the model-based stages
    differentiate the plant with; see :class:`~ks_torchrl.solver.SpectralSolver`.

    **Reward.** ``reward="distance"`` (default): :math:`r = -d`, :math:`d = \|v - v_T\|_2 / \sqrt N`
    the RMS distance over the grid; ``"squared_distance"``: :math:`-d^2`; or any callable
    ``(state, action, distance) -> (*batch, 1)``.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = KuramotoSivashinskyEnv(target="E2", batch_size=[8])
        >>> check_env_specs(env)
        >>> td = env.rollout(3)
        >>> td["next", "observation"].shape
        torch.Size([8, 3, 4])
    """

    def __init__(self, target="E2", batch_size=(), device=None, L: float = 22.0, N: int = 64,
                 dt: float = 0.05, scheme: str = "sirk3", dtype=torch.float64, control_interval: int = 5,
                 horizon: int = 400, initial="attractor", initial_noise: float = 1e-4, initial_seed: int = 0,
                 reward="distance", actuator_positions=None, actuator_sigma: float = 0.4,
                 actuator_normalisation: str = "std", sensor_positions=None, action_bound: float = 0.5,
                 n_actuators: int = 4, actuator_gain: float = 1.0, n_sensors: int = 4,
                 sensor_placement: str = "staggered", sensor_sigma: float = 0.0, local_distance: bool = False,
                 divergence_threshold: float = 10.0, divergence_penalty: float = -100.0,
                 out_of_range: str = "clip", dealias: bool = False, include_state: bool = True,
                 solver_backend: str = "fft", compile_solver: bool = False, compile_gradient: bool = False):
        reward = resolve_reward(reward)
        solver = ks_solver(L=L, N=N, dt=dt, scheme=scheme, dtype=dtype, device=device, dealias=dealias,
                           backend=solver_backend, compile=compile_solver, compile_gradient=compile_gradient)
        self.target_name = target if isinstance(target, str) else None
        actuator_positions, sensor_positions = layout(L, n_actuators, n_sensors, sensor_placement,
                                                      actuator_positions, sensor_positions)
        sensors = (GaussianSensors(solver.grid, sensor_positions, sensor_sigma) if sensor_sigma > 0
                   else PointSensors(solver.grid, sensor_positions))
        actuators = GaussianActuators(solver.grid, actuator_positions, actuator_sigma, actuator_normalisation,
                                      actuator_gain)
        plant = Plant(solver, actuators, sensors, resolve_target(target, L, N),
                      control_interval=control_interval, action_bound=action_bound)
        super().__init__(
            plant, initial=resolve_initial(initial, L, N, dt, scheme, initial_noise, initial_seed),
            reward=reward, horizon=horizon, divergence_threshold=divergence_threshold,
            divergence_penalty=divergence_penalty, out_of_range=out_of_range, include_state=include_state,
            batch_size=batch_size, device=solver.device, local_distance=local_distance)
