r"""The controlled plant and its closed loop: the physics of a control problem, without TorchRL.

A :class:`Plant` composes a :class:`~ks_torchrl.solver.SpectralSolver`,
:class:`~ks_torchrl.solver.GaussianActuators`, :class:`~ks_torchrl.solver.PointSensors`, a
target state and a control interval. It is the only place outside ``solver/`` where the
actuators' forcing is applied: the TorchRL env (:class:`~ks_torchrl.envs.SpectralPDEEnv`), the
analytic-policy-gradient trainer, the open-loop optimiser and the receding-horizon controller
all advance the physics through :meth:`Plant.step`, and the last three close the loop with
:func:`closed_loop`.

As exponax keeps a stepper as a small object that everything else composes, the plant is a
small object: it holds no batch, no episode and no random generator; the caller holds the state.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

from ..solver import GaussianActuators, PointSensors, SpectralSolver
from .objectives import rms_distance


class Plant:
    r"""Solver, actuators, sensors, target and control interval of one control problem.

    One control step holds the amplitudes :math:`a` for ``control_interval`` solver steps of
    :math:`v_t = \mathcal{L}v + \mathcal{P}f(v) + \sum_i a_i\phi_i(x)`. Amplitudes are bounded
    by ``action_bound`` (the caller clips or refuses; :meth:`step` applies what it is given).
    States are ``(*batch, *state_shape)`` tensors of the solver's dtype and device: ``(*batch, N)``
    on a line, ``(*batch, N_y, N_x)`` in a box; actions and readings are vectors in both.

    Examples:
        The paper's actuators and sensors on the KS solver, with the target zero:

        >>> import torch
        >>> from ks_torchrl.solver import GaussianActuators, PointSensors, ks_solver
        >>> solver = ks_solver()
        >>> plant = Plant(solver, GaussianActuators(solver.grid), PointSensors(solver.grid),
        ...               target=torch.zeros(64, dtype=torch.float64))
        >>> v = torch.sin(solver.grid.x * 2 * torch.pi / 22.0).expand(3, 64)   # 3 plants
        >>> plant.distance(v)
        tensor([[0.7071],
                [0.7071],
                [0.7071]], dtype=torch.float64)
        >>> plant.step(v, torch.full((3, 4), 0.5)).shape, plant.observe(v).shape, plant.control_dt
        (torch.Size([3, 64]), torch.Size([3, 4]), 0.25)
    """

    def __init__(self, solver: SpectralSolver, actuators: GaussianActuators, sensors: PointSensors,
                 target: torch.Tensor, control_interval: int = 5, action_bound: float = 0.5):
        if not (isinstance(control_interval, int) and control_interval >= 1):
            raise ValueError(f"control_interval must be a positive integer, got {control_interval!r}")
        if not action_bound > 0:
            raise ValueError(f"action_bound must be positive, got {action_bound!r}")
        shape = solver.grid.shape
        target = torch.as_tensor(target, dtype=solver.dtype)
        if target.numel() != solver.grid.n_points:
            raise ValueError(f"target must have {solver.grid.n_points} grid values {shape}, got shape {tuple(target.shape)}")
        target = target.reshape(shape)
        self.solver, self.actuators, self.sensors = solver, actuators, sensors
        self.target = target.to(solver.device)
        self.control_interval = control_interval
        self.action_bound = float(action_bound)

    @property
    def n_actuators(self) -> int:
        """The number of actuators (the length of an action)."""
        return self.actuators.n_actuators

    @property
    def n_sensors(self) -> int:
        """The number of sensors (the length of a reading)."""
        return self.sensors.n_sensors

    @property
    def grid_size(self) -> int:
        """The number of grid points of a state (``N`` on a line, ``N_x N_y`` in a box)."""
        return self.solver.grid.n_points

    @property
    def state_shape(self) -> tuple:
        """The shape of one state: ``(N,)`` on a line, ``(N_y, N_x)`` in a box."""
        return self.solver.grid.shape

    @property
    def dtype(self) -> torch.dtype:
        """The solver's dtype, that of the states."""
        return self.solver.dtype

    @property
    def device(self) -> torch.device:
        """The solver's device, that of the states."""
        return self.solver.device

    @property
    def control_dt(self) -> float:
        """The time between two actions, ``control_interval * dt``."""
        return self.control_interval * self.solver.dt

    def step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The state one control interval later under amplitudes ``action`` ``(*batch, n_actuators)``."""
        forcing = self.actuators.forcing(action.to(self.solver.dtype))
        return self.solver.advance(state, self.control_interval, forcing)

    def rollout(self, state: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """States ``(B, K + 1, N)``, the start first, under the amplitudes ``actions``
        ``(B, K, n_actuators)``: :meth:`step` ``K`` times (one graph node when differentiated)."""
        forcing = self.actuators.forcing(actions.to(self.solver.dtype))
        return self.solver.advance_sequence(state, self.control_interval, forcing)

    def observe(self, state: torch.Tensor) -> torch.Tensor:
        """Sensor readings ``(*batch, n_sensors)`` in the solver's dtype."""
        return self.sensors(state)

    def distance(self, state: torch.Tensor) -> torch.Tensor:
        """RMS distance to the target, ``(*batch, 1)`` (:func:`~ks_torchrl.plant.rms_distance`)."""
        return rms_distance(state, self.target)

    def local_distance(self, state: torch.Tensor) -> torch.Tensor:
        """RMS distance to the target over each actuator's cell, ``(*batch, n_actuators)``: the grid
        points nearer to that actuator than to any other (around the period; a point midway belongs
        to the actuator on its left). The cells partition the grid, so the mean of the squares over
        equal cells is the square of :meth:`distance`: the local reward of one agent per actuator.

        Examples:
            >>> import torch
            >>> from ks_torchrl.solver import GaussianActuators, PointSensors, ks_solver
            >>> solver = ks_solver()
            >>> plant = Plant(solver, GaussianActuators(solver.grid), PointSensors(solver.grid), torch.zeros(64))
            >>> v = torch.zeros(64, dtype=torch.float64); v[:9] = 1.0; v[-7:] = 1.0   # the cell of x = 0
            >>> plant.local_distance(v)
            tensor([1., 0., 0., 0.], dtype=torch.float64)
        """
        return ((state - self.target).pow(2).flatten(-self.solver.grid.ndim) @ self.cell_average).sqrt()

    @property
    def cell_average(self) -> torch.Tensor:
        """``(N, n_actuators)``: column ``i`` averages over the cell of actuator ``i`` (:meth:`local_distance`)."""
        if getattr(self, "_cell_average", None) is None:
            grid, positions = self.solver.grid, self.actuators.positions
            if grid.ndim == 1:
                L = grid.L
                x = grid.x.to(torch.float64).cpu()
                d = torch.remainder(x[:, None] - positions[None, :] + L / 2, L) - L / 2
                nearest = (d.abs() - 1e-9 * L * (d > 0)).argmin(1)   # midway: the actuator on the left
            else:   # the nearest actuator around the period, ties to the first of the lattice's order
                d = grid.wrapped_offsets(positions).reshape(grid.n_points, positions.shape[0], 2)
                nearest = (d.pow(2).sum(-1) + 1e-12 * torch.arange(positions.shape[0])).argmin(1)
            member = torch.nn.functional.one_hot(nearest, positions.shape[0]).to(torch.float64)
            self._cell_average = (member / member.sum(0).clamp(min=1)).to(self.device, self.dtype)
        return self._cell_average

    def target_readings(self, frames: int = 1) -> torch.Tensor:
        """The sensors' readings at the target, repeated over a history of ``frames`` (float32)."""
        return self.sensors(self.target).float().repeat(max(1, frames))


@dataclass
class Trajectory:
    """What :func:`closed_loop` returns, ``K`` control steps from ``B`` starts.

    ``states`` ``(B, K+1, N)`` and ``observations`` ``(B, K+1, n_sensors)`` hold the start and
    every control step; ``distances`` ``(B, K+1)`` the RMS distance of each state (index 0: the
    start); ``actions`` ``(B, K, n_actuators)`` the amplitudes applied at steps ``0..K-1``;
    ``memory`` a recurrent policy's memory after the last step (``None`` for a policy without one).
    """
    states: torch.Tensor
    observations: torch.Tensor
    distances: torch.Tensor
    actions: torch.Tensor
    memory: torch.Tensor | None = None


def closed_loop(plant: Plant, state: torch.Tensor, steps: int, policy: Callable | None = None,
                actions: torch.Tensor | None = None, frames: int = 1, policy_input: str = "observation",
                grad: bool = False, history: torch.Tensor | None = None, memory: torch.Tensor | None = None) -> Trajectory:
    r"""Step ``plant`` from ``state`` ``(B, N)`` for ``steps`` control steps, under a ``policy`` or
    under an action sequence ``actions`` ``(B, steps, n_actuators)``, with the autograd graph kept
    when ``grad`` (backpropagation through time through the solver).

    ``policy`` maps a float32 input ``(B, n_in)`` to amplitudes ``(B, n_actuators)``. With
    ``policy_input="observation"`` the input is the history of the last ``frames`` sensor readings,
    oldest first and padded with the first reading at the start, as TorchRL's ``CatFrames`` gives
    it in the env, so a network trained here runs unchanged there; with ``"state"`` it is the full
    state. A policy's amplitudes are clipped to the plant's bound as the env clips them.
    ``history`` ``(B, frames * n_sensors)`` (float32) continues a loop that ran before (a window of
    a longer trajectory, as SHAC's); :func:`frame_histories` gives every step's history.
    ``memory``: the policy is recurrent, ``policy(input, memory) -> (amplitudes, memory)``, run from
    this memory (zeros at an episode's start); the trajectory's ``memory`` is the last one, and the
    gradient flows through the memory as through the solver.

    Examples:
        Four control steps of 3 plants with the actuators off, then the gradient of the final
        distance with respect to an action sequence (one autograd node through the solver):

        >>> import torch
        >>> from ks_torchrl.solver import GaussianActuators, PointSensors, ks_solver
        >>> solver = ks_solver()
        >>> plant = Plant(solver, GaussianActuators(solver.grid), PointSensors(solver.grid), torch.zeros(64))
        >>> v = 0.1 * torch.randn(3, 64, dtype=torch.float64)
        >>> off = lambda history: torch.zeros(history.shape[0], 4)   # 2 frames of 4 readings in
        >>> traj = closed_loop(plant, v, steps=4, policy=off, frames=2)
        >>> traj.states.shape, traj.observations.shape, traj.distances.shape, traj.actions.shape
        (torch.Size([3, 5, 64]), torch.Size([3, 5, 4]), torch.Size([3, 5]), torch.Size([3, 4, 4]))
        >>> actions = torch.zeros(3, 4, 4, dtype=torch.float64, requires_grad=True)
        >>> closed_loop(plant, v, steps=4, actions=actions, grad=True).distances[:, -1].sum().backward()
        >>> actions.grad.shape
        torch.Size([3, 4, 4])
    """
    if (policy is None) == (actions is None):
        raise ValueError("closed_loop: give exactly one of policy= and actions=")
    if not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"closed_loop: steps must be a positive integer, got {steps!r}")
    if policy_input not in ("observation", "state"):
        raise ValueError(f"closed_loop: policy_input must be 'observation' or 'state', got {policy_input!r}")
    if state.dim() != 1 + len(plant.state_shape) or tuple(state.shape[1:]) != plant.state_shape:
        raise ValueError(f"closed_loop: state must have shape (B, {', '.join(map(str, plant.state_shape))}), "
                         f"got {tuple(state.shape)}")
    if actions is not None and (actions.dim() != 3 or actions.shape[0] != state.shape[0]
                                or actions.shape[1] < steps or actions.shape[2] != plant.n_actuators):
        raise ValueError(f"closed_loop: actions must have shape ({state.shape[0]}, >= {steps}, "
                         f"{plant.n_actuators}), got {tuple(actions.shape)}")
    frames = max(1, int(frames))
    with torch.set_grad_enabled(grad):
        if policy is None:   # an open loop: the whole sequence at once, then the readings
            applied = actions[:, :steps]
            states = plant.rollout(state, applied)
            return Trajectory(states=states, observations=plant.observe(states),
                              distances=plant.distance(states)[..., 0], actions=applied)
        v = state
        reading = plant.observe(v)
        states, readings, applied = [v], [reading], []
        if history is None:
            history = [reading.float()] * frames
        else:
            if history.shape != (state.shape[0], frames * plant.n_sensors):
                raise ValueError(f"closed_loop: history must have shape ({state.shape[0]}, {frames * plant.n_sensors}), "
                                 f"got {tuple(history.shape)}")
            history = list(history.float().reshape(state.shape[0], frames, plant.n_sensors).unbind(1))
        for k in range(steps):
            x = v.float().flatten(1) if policy_input == "state" else torch.cat(history[-frames:], dim=-1)
            if memory is None:
                a = policy(x)
            else:
                a, memory = policy(x, memory)
            a = a.clamp(-plant.action_bound, plant.action_bound)
            v = plant.step(v, a)
            reading = plant.observe(v)
            states.append(v)
            readings.append(reading)
            applied.append(a)
            history.append(reading.float())
        states = torch.stack(states, 1)
        return Trajectory(states=states, observations=torch.stack(readings, 1),
                          distances=plant.distance(states)[..., 0], actions=torch.stack(applied, 1), memory=memory)


def frame_histories(observations: torch.Tensor, frames: int, history: torch.Tensor | None = None) -> torch.Tensor:
    """The policy's input at every step of a :class:`Trajectory`: ``(B, K+1, frames * n_sensors)``
    float32 from its ``observations`` ``(B, K+1, n_sensors)``, oldest reading first, starting from
    ``history`` (as given to :func:`closed_loop`) or from the first reading repeated."""
    b, _, n = observations.shape
    obs = observations.float()
    start = obs[:, :1].expand(b, frames, n) if history is None else history.float().reshape(b, frames, n)
    readings = torch.cat([start, obs[:, 1:]], dim=1)   # (B, frames + K, n)
    return readings.unfold(1, frames, 1).transpose(-1, -2).reshape(b, -1, frames * n)


__all__ = ["Plant", "Trajectory", "closed_loop", "frame_histories"]
