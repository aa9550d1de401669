"""A generic batched TorchRL env for control of a periodic spectral PDE on a line or in a box."""
from __future__ import annotations


import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data.tensor_specs import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ..plant import InitialCondition, NegativeDistance, Plant
from ..transforms._mask import reset_mask


_F32_MAX = torch.finfo(torch.float32).max


def _to_float32(x: torch.Tensor) -> torch.Tensor:
    """Cast to float32, saturating at its largest finite value rather than overflowing to inf."""
    return x.clamp(-_F32_MAX, _F32_MAX).float()


def fourier_moduli(state: torch.Tensor, n_modes: int = 3, grid=None) -> torch.Tensor:
    r"""Translation-invariant amplitudes :math:`2|\hat v_n|/N`, :math:`n = 1..n_{modes}`, along the last axis.

    In a box (``grid`` a 2D :class:`~ks_torchrl.solver.SpectralGrid`, states ``(*batch, N_y, N_x)``):
    the RMS amplitude of each shell of lattice wavenumbers :math:`|n| \in [j - \tfrac12, j + \tfrac12)`,
    :math:`j = 1..n_{modes}` (:meth:`~ks_torchrl.solver.SpectralGrid.shell_power`), invariant under
    translations along both axes."""
    if grid is None or grid.ndim == 1:
        return torch.fft.rfft(state, dim=-1)[..., 1:n_modes + 1].abs() * (2.0 / state.shape[-1])
    return grid.shell_power(state)[..., 1:n_modes + 1].sqrt()


class SpectralPDEEnv(EnvBase):
    r"""Batched control of :math:`v_t = \mathcal{L}v + \mathcal{N}(v) + \sum_i a_i \phi_i(x)` on a periodic grid.

    The same env serves a line and a box: the state is ``(*batch, *state_shape)``, ``(*batch, N)``
    or ``(*batch, N_y, N_x)``; actions, readings and distances are vectors either way.

    The physics is a :class:`~ks_torchrl.plant.Plant` (solver, actuators :math:`\phi_i`, sensors,
    target, control interval, action bound); the env adds TorchRL's duties: specs, checks of the
    action, resets from an :class:`~ks_torchrl.plant.InitialCondition` sampler, the reward
    callable ``reward(state, action, distance) -> (*batch, 1)``, episodes and TensorDicts.

    One :meth:`step` is one :meth:`Plant.step <ks_torchrl.plant.Plant.step>` of all plants of
    the batch at once; the state stays on the env's device.

    TensorDict keys (all plants, shape ``(*batch, ...)``):

    * ``"observation"``: sensor readings, float32 ``(*batch, n_sensors)``; the default policy input.
    * ``"state"`` and ``"fourier"`` (omitted with ``include_state=False``, e.g. to keep them out
      of a replay buffer): ``"state"`` is the full grid state :math:`v(x_j)`, solver dtype ``(*batch, *state_shape)``.
    * ``"fourier"``: amplitudes :math:`2|\hat v_n|/N` of the modes :math:`n = 1..n_{fourier}`
      (in a box: the RMS of each wavenumber shell, :func:`fourier_moduli`), float32; translation
      invariant (the phase-space coordinates of the figures).
    * ``"distance"``: RMS distance to the target :math:`\|v - v_T\|_2/\sqrt N`, float32 ``(*batch, 1)``.
    * ``"action"``: actuator amplitudes in ``[-action_bound, action_bound]``, float32.
    * ``"reward"``: ``reward(state, action, distance)`` after the step, float32 ``(*batch, 1)``.
    * ``"done"``, ``"terminated"``, ``"truncated"``: ``truncated`` after ``horizon`` control steps;
      ``terminated`` when the distance exceeds ``divergence_threshold`` or the state stops being
      finite. The reward of a terminating step is ``divergence_penalty``, and the plant is
      frozen at its last state within bounds (that is the ``("next", "state")`` of the step), so
      no NaN or inf ever enters a TensorDict (float32 keys also saturate instead of overflowing).

    Bad input: a NaN or infinite action raises ``ValueError`` naming the plants; a wrong shape
    raises ``ValueError`` with the expected shape; out-of-range actions are clipped to the spec
    (``out_of_range="clip"``, default) or rejected (``"raise"``).

    Examples:
        The KS plant steered to zero, every episode from the same state :math:`\sin(2\pi x/L)`
        (RMS distance :math:`1/\sqrt 2` from zero):

        >>> from torchrl.envs.utils import check_env_specs
        >>> from ks_torchrl.plant import FixedState
        >>> from ks_torchrl.solver import GaussianActuators, PointSensors, ks_solver
        >>> solver = ks_solver()
        >>> plant = Plant(solver, GaussianActuators(solver.grid), PointSensors(solver.grid), torch.zeros(64))
        >>> env = SpectralPDEEnv(plant, FixedState(torch.sin(solver.grid.x * 2 * torch.pi / 22.0)),
        ...                      horizon=10, batch_size=[2])
        >>> check_env_specs(env)
        >>> env.reset()["distance"]
        tensor([[0.7071],
                [0.7071]])
        >>> env.rollout(3)["next", "reward"].shape
        torch.Size([2, 3, 1])
    """

    batch_locked = True

    def __init__(self, plant: Plant, initial: InitialCondition, reward=None, horizon: int = 400,
                 divergence_threshold: float = 10.0, divergence_penalty: float = -100.0, out_of_range: str = "clip",
                 n_fourier: int = 3, include_state: bool = True, batch_size=(), device=None,
                 local_distance: bool = False):
        if not isinstance(plant, Plant):
            raise TypeError(f"plant must be a ks_torchrl.plant.Plant, got {type(plant).__name__}")
        device = torch.device(device) if device is not None else plant.device
        super().__init__(device=device, batch_size=torch.Size(batch_size))
        if plant.device != device:
            raise ValueError(f"solver device {plant.device} differs from env device {device}")
        if not (isinstance(horizon, int) and horizon >= 1):
            raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
        if out_of_range not in ("clip", "raise"):
            raise ValueError(f"out_of_range must be 'clip' or 'raise', got {out_of_range!r}")
        self.plant = plant
        self.initial = initial
        self.reward_fn = reward if reward is not None else NegativeDistance()
        self.horizon = horizon
        self.divergence_threshold = float(divergence_threshold)
        self.divergence_penalty = float(divergence_penalty)
        self.out_of_range = out_of_range
        self.n_fourier = n_fourier
        self.include_state, self.local_distance = bool(include_state), bool(local_distance)
        self.rng = torch.Generator()
        self._state = torch.zeros(*self.batch_size, *plant.state_shape, dtype=plant.dtype, device=device)
        self._steps = torch.zeros(*self.batch_size, 1, dtype=torch.int64, device=device)
        self._make_specs()

    # -- specs ---------------------------------------------------------------------------------
    def _make_specs(self):
        b, dev = self.batch_size, self.device
        shape = self.plant.state_shape
        keys = dict(observation=Unbounded((*b, self.sensors.n_sensors), dtype=torch.float32, device=dev),
                    distance=Unbounded((*b, 1), dtype=torch.float32, device=dev))
        if self.local_distance:
            keys.update(local_distance=Unbounded((*b, self.actuators.n_actuators), dtype=torch.float32, device=dev))
        if self.include_state:
            keys.update(state=Unbounded((*b, *shape), dtype=self.solver.dtype, device=dev),
                        fourier=Unbounded((*b, self.n_fourier), dtype=torch.float32, device=dev))
        self.observation_spec = Composite(**keys, shape=b, device=dev)
        self.action_spec = Bounded(-self.action_bound, self.action_bound, (*b, self.actuators.n_actuators),
                                   dtype=torch.float32, device=dev)
        self.reward_spec = Unbounded((*b, 1), dtype=torch.float32, device=dev)
        flag = Categorical(2, (*b, 1), dtype=torch.bool, device=dev)
        self.full_done_spec = Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(),
                                        shape=b, device=dev)

    # -- observation -----------------------------------------------------------------------------
    def _observe(self, state: torch.Tensor, distance: torch.Tensor | None = None) -> dict:
        # ``state`` is never modified in place (each step and reset makes a new tensor), so it is
        # handed to the TensorDict without a copy.
        if distance is None:
            distance = self.plant.distance(state)
        out = {"observation": _to_float32(self.plant.observe(state)), "distance": _to_float32(distance)}
        if self.local_distance:
            out["local_distance"] = _to_float32(self.plant.local_distance(state))
        if self.include_state:
            out.update(state=state, fourier=_to_float32(fourier_moduli(state, self.n_fourier, self.solver.grid)))
        return out

    # -- EnvBase API -----------------------------------------------------------------------------
    def _set_seed(self, seed: int | None):
        self.rng = torch.Generator().manual_seed(int(seed) if seed is not None else torch.seed())

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if self.batch_size:
            mask = reset_mask(tensordict, self.batch_size, self.device)
        else:
            mask = torch.ones((), dtype=torch.bool, device=self.device)
        n_new = int(mask.sum())
        if n_new:
            new = self.initial.sample(n_new, self.rng).to(self.device, self.solver.dtype)
            state = self._state.clone()
            state[mask] = new.reshape(-1, *self.plant.state_shape) if self.batch_size else new[0].reshape(self.plant.state_shape)
            self._state = state
            self._steps[mask] = 0
        out = self._observe(self._state)
        false = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        out.update(done=false, terminated=false.clone(), truncated=false.clone())
        # Every value is built here with the env's batch shape and device, so the checks of the
        # public constructor are skipped (about 80 us a step, a tenth of the env's overhead).
        return TensorDict._new_unsafe(out, batch_size=self.batch_size, device=self.device)

    def _check_action(self, action: torch.Tensor) -> torch.Tensor:
        expected = (*self.batch_size, self.actuators.n_actuators)
        if tuple(action.shape) != expected:
            raise ValueError(f"action must have shape {expected}, got {tuple(action.shape)}")
        finite = torch.isfinite(action).all(-1)
        if not bool(finite.all()):
            bad = torch.nonzero(~finite).tolist() if self.batch_size else [[]]
            raise ValueError(f"non-finite action for plant(s) {bad}; nothing was stepped")
        if self.out_of_range == "raise":
            over = (action.abs() > self.action_bound).any(-1)
            if bool(over.any()):
                bad = torch.nonzero(over).tolist() if self.batch_size else [[]]
                raise ValueError(f"action outside [-{self.action_bound}, {self.action_bound}] "
                                 f"for plant(s) {bad}")
        return action.clamp(-self.action_bound, self.action_bound)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self._check_action(tensordict.get("action"))
        new = self.plant.step(self._state, action)
        distance = self.plant.distance(new)
        # A non-finite state has a NaN or inf distance, so this one comparison catches both.
        terminated = ~(distance <= self.divergence_threshold)
        reward = self.reward_fn(new, action, distance).float()
        # A diverged plant is frozen at its last state within bounds: what enters the
        # TensorDict stays finite, and the episode ends there.
        if bool(terminated.any()):
            frozen = terminated.reshape(*terminated.shape[:-1], *([1] * len(self.plant.state_shape)))
            new = torch.where(frozen, self._state, new)
            distance = self.plant.distance(new)
        out = self._observe(new, distance)
        reward = torch.where(terminated, torch.full_like(reward, self.divergence_penalty), reward)
        self._steps = self._steps + 1
        truncated = self._steps >= self.horizon
        self._state = new
        out.update(reward=reward, done=terminated | truncated, terminated=terminated, truncated=truncated)
        # Every value is built here with the env's batch shape and device, so the checks of the
        # public constructor are skipped (about 80 us a step, a tenth of the env's overhead).
        return TensorDict._new_unsafe(out, batch_size=self.batch_size, device=self.device)

    # -- the plant's parts, for the baselines and analyses that read them ----------------------
    @property
    def solver(self):
        """The plant's :class:`~ks_torchrl.solver.SpectralSolver`."""
        return self.plant.solver

    @property
    def actuators(self):
        """The plant's :class:`~ks_torchrl.solver.GaussianActuators`."""
        return self.plant.actuators

    @property
    def sensors(self):
        """The plant's :class:`~ks_torchrl.solver.PointSensors`."""
        return self.plant.sensors

    @property
    def target(self) -> torch.Tensor:
        """The target state ``state_shape`` in the solver's dtype."""
        return self.plant.target

    @property
    def control_interval(self) -> int:
        """Solver steps per control step (an action is held that long)."""
        return self.plant.control_interval

    @property
    def action_bound(self) -> float:
        """The largest actuator amplitude; actions lie in ``[-action_bound, action_bound]``."""
        return self.plant.action_bound

    @property
    def control_dt(self) -> float:
        """The time between two actions, ``control_interval * dt``."""
        return self.plant.control_dt

    @property
    def state(self) -> torch.Tensor:
        """The plants' current states ``(*batch, *state_shape)`` in the solver's dtype (a copy)."""
        return self._state.clone()

    @property
    def time_steps(self) -> torch.Tensor:
        """Control steps since each plant's last reset, ``(*batch, 1)``."""
        return self._steps.clone()


__all__ = ["SpectralPDEEnv"]
