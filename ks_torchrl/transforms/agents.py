"""One agent per actuator: the env's readings, action, reward and done as one group of agents.

TorchRL's multi-agent envs (VMAS, PettingZoo) hand their agents' entries under a group key,
``("agents", "observation")`` ``(*batch, n_agents, ...)`` and so on, for its multi-agent modules
(``MultiAgentMLP``) and losses (``loss.set_keys(reward=("agents", "reward"), ...)``). TorchRL has no
transform that splits one plant's readings into per-actuator windows, so :class:`ActuatorAgents`
is written here, on :class:`torchrl.envs.Transform`.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import Transform

GROUP = "agents"


def sensor_windows(actuators: torch.Tensor, sensors: torch.Tensor, L, window: int) -> torch.Tensor:
    """``(n_actuators, window)`` indices of each actuator's ``window`` nearest sensors around the
    period, ordered from left to right, so that a shift of the plant by one actuator spacing
    shifts the windows by one actuator (translation equivariance, where the layout repeats).

    In a box (positions ``(n, 2)``, ``L`` the pair ``(L_x, L_y)``) the sensors form a lattice and
    each actuator reads the ``window x window`` block of it nearest to it, periodic in both
    directions: ``(n_actuators, window**2)`` indices, row by row (y, then x, each increasing).

    Examples:
        >>> act = torch.tensor([0.0, 5.5, 11.0, 16.5]); sen = act + 2.75   # the paper's layout
        >>> sensor_windows(act, sen, 22.0, 2).tolist()
        [[3, 0], [0, 1], [1, 2], [2, 3]]
        >>> box = [[x, y] for y in (0.0, 1.0, 2.0) for x in (0.0, 1.0, 2.0)]   # a 3 x 3 lattice
        >>> sensor_windows(torch.tensor([[0.0, 0.0]]), torch.tensor(box), (3.0, 3.0), 3).tolist()
        [[8, 6, 7, 2, 0, 1, 5, 3, 4]]
    """
    if sensors.dim() == 2:
        return _plane_windows(actuators, sensors, tuple(L), window)
    n_sensors = sensors.shape[0]
    if not (isinstance(window, int) and 1 <= window <= n_sensors):
        raise ValueError(f"window={window!r} must be an integer from 1 to the {n_sensors} sensors")
    d = torch.remainder(sensors[None, :] - actuators[:, None] + L / 2, L) - L / 2   # signed, (n_act, n_sen)
    key = d.abs() + 1e-9 * L * (d > 0)   # midway: the sensor on the left first, as the cells do
    nearest = key.argsort(dim=1, stable=True)[:, :window]
    order = torch.gather(d, 1, nearest).argsort(1)
    return torch.gather(nearest, 1, order)


def _nearest(offsets: torch.Tensor, length: float, k: int) -> torch.Tensor:
    """The ``k`` nearest of the distinct signed ``offsets`` (midway: the left one first), increasing."""
    values = torch.unique(torch.round(offsets / (1e-9 * length)) * (1e-9 * length))
    key = values.abs() + 1e-9 * length * (values > 0)
    return values[key.argsort(stable=True)[:k]].sort().values


def _plane_windows(actuators, sensors, lengths, window: int) -> torch.Tensor:
    lengths_t = torch.tensor(lengths, dtype=torch.float64)
    d = torch.remainder(sensors[None, :, :].double() - actuators[:, None, :].double() + lengths_t / 2,
                        lengths_t) - lengths_t / 2                                   # (n_act, n_sen, 2)
    columns = torch.unique(torch.round(sensors[:, 0].double() / (1e-9 * lengths[0]))).numel()
    rows = torch.unique(torch.round(sensors[:, 1].double() / (1e-9 * lengths[1]))).numel()
    if columns * rows != sensors.shape[0]:
        raise ValueError(f"a {window} x {window} window needs the sensors on a lattice, got {sensors.shape[0]} sensors "
                         f"in {columns} columns and {rows} rows")
    if not (isinstance(window, int) and 1 <= window <= min(columns, rows)):
        raise ValueError(f"window={window!r} must be an integer from 1 to the lattice's {min(columns, rows)} "
                         f"sensors along its shorter side")
    out = []
    for i in range(actuators.shape[0]):
        xs = _nearest(d[i, :, 0], lengths[0], window)
        ys = _nearest(d[i, :, 1], lengths[1], window)
        tol = 1e-6 * min(lengths)
        row = []
        for y in ys:
            for x in xs:
                hit = ((d[i, :, 0] - x).abs() < tol) & ((d[i, :, 1] - y).abs() < tol)
                row.append(int(torch.nonzero(hit)[0]))
        out.append(row)
    return torch.tensor(out, dtype=torch.long)


def agent_windows(observation: torch.Tensor, windows: torch.Tensor, frames: int, n_sensors: int) -> torch.Tensor:
    """``(*batch, frames * n_sensors)`` readings (the history, oldest frame first) to each agent's
    window over every frame, ``(*batch, n_agents, frames * window)``, frame by frame; ``windows`` as
    :func:`sensor_windows` gives them."""
    batch = observation.shape[:-1]
    local = observation.reshape(*batch, frames, n_sensors)[..., windows]   # (*batch, frames, n_agents, window)
    return local.movedim(-3, -2).reshape(*batch, windows.shape[0], -1)


def agent_inputs(observation: torch.Tensor, windows: torch.Tensor, frames: int, n_sensors: int,
                 setpoint: torch.Tensor | None = None) -> torch.Tensor:
    """Each agent's input: its window over every frame (:func:`agent_windows`) and, with
    ``setpoint`` ``(n_agents, window)``, the target's readings in its window after them (the
    setpoint each agent steers its window to; a constant per agent)."""
    local = agent_windows(observation, windows, frames, n_sensors)
    if setpoint is None or setpoint.shape[-1] == 0:
        return local
    return torch.cat([local, setpoint.to(local.dtype).expand(*local.shape[:-1], setpoint.shape[-1])], -1)


class ActuatorAgents(Transform):
    r"""The plant as ``n_agents = n_actuators`` agents, each reading the window of its nearest
    sensors (over the frame history that ``CatFrames`` stacked before this transform), acting on its
    own actuator and rewarded by its own cell.

    Entries added under ``("agents", ...)``, shape ``(*batch, n_agents, ...)``:

    * ``"observation"``: ``(frames * window)``, frame by frame, each the window's readings left to right
      (with ``setpoint``, the target's readings in the window after them: ``(frames + 1) * window``;
      a target that is not uniform, such as E2 tiled, differs from agent to agent, and a net shared
      by every agent learns from it which part of the target its actuator sits under);
    * ``"reward"`` ``(1)``: ``reward(None, a_i, d_i)`` of the recipe's reward on the agent's own
      action :math:`a_i` and its cell's RMS distance :math:`d_i` (``"local_distance"`` of the env:
      :meth:`~ks_torchrl.plant.Plant.local_distance`), the divergence penalty where the plant diverged;
    * ``"done"``, ``"terminated"``, ``"truncated"`` ``(1)``: the plant's flags expanded to its agents
      (data for the losses; the plant's own flags still drive the resets).

    The policy writes ``("agents", "action")`` ``(*batch, n_agents, 1)``; the plant receives it as
    ``"action"`` ``(*batch, n_actuators)``.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl.envs.utils import check_env_specs
        >>> from ks_torchrl.envs import KuramotoSivashinskyEnv
        >>> base = KuramotoSivashinskyEnv(batch_size=[3], n_actuators=8, n_sensors=8, local_distance=True)
        >>> env = TransformedEnv(base, ActuatorAgents.for_plant(base.plant, window=2))
        >>> check_env_specs(env)
        >>> td = env.rollout(4)
        >>> td["agents", "observation"].shape, td["next", "agents", "reward"].shape
        (torch.Size([3, 4, 8, 2]), torch.Size([3, 4, 8, 1]))
    """

    def __init__(self, windows: torch.Tensor, n_sensors: int, action_bound: float, frames: int = 1,
                 reward=None, divergence_penalty: float = -100.0, setpoint: torch.Tensor | None = None):
        super().__init__(in_keys=[], out_keys=[])
        self.register_buffer("windows", torch.as_tensor(windows, dtype=torch.long))
        if self.windows.ndim != 2:
            raise ValueError(f"windows must be (n_agents, window) indices, got shape {tuple(self.windows.shape)}")
        if setpoint is not None and tuple(torch.as_tensor(setpoint).shape) != (int(n_sensors),):
            raise ValueError(f"setpoint must be the target's {n_sensors} readings, got shape "
                             f"{tuple(torch.as_tensor(setpoint).shape)}")
        # each agent's window of the target's readings, (n_agents, window); (n_agents, 0) without one
        self.register_buffer("setpoint", torch.zeros(self.windows.shape[0], 0) if setpoint is None else
                             torch.as_tensor(setpoint, dtype=torch.float32)[self.windows])
        self.n_sensors, self.frames, self.action_bound = int(n_sensors), int(frames), float(action_bound)
        self.reward_fn, self.divergence_penalty = reward, float(divergence_penalty)

    @classmethod
    def for_plant(cls, plant, window: int, frames: int = 1, reward=None, divergence_penalty: float = -100.0,
                  setpoint: bool = False):
        """The transform of ``plant``'s layout: each actuator's ``window`` nearest sensors (with
        ``setpoint``, and the target's readings there)."""
        windows = sensor_windows(plant.actuators.positions, plant.sensors.positions, plant.solver.grid.L, window)
        # a window of k x k sensors in a box: its observation holds k**2 readings a frame
        target = plant.observe(plant.target.unsqueeze(0))[0].float().cpu() if setpoint else None
        return cls(windows, plant.n_sensors, plant.action_bound, frames, reward, divergence_penalty, target)

    @property
    def n_agents(self) -> int:
        return self.windows.shape[0]

    def agent_observation(self, observation: torch.Tensor) -> torch.Tensor:
        """``(*batch, frames * n_sensors)`` readings to ``(*batch, n_agents, width)``: each agent's
        window over every frame, and its setpoint where the transform has one."""
        return agent_inputs(observation, self.windows, self.frames, self.n_sensors, self.setpoint)

    @property
    def width(self) -> int:
        """The values of one agent's observation."""
        return self.frames * self.windows.shape[1] + self.setpoint.shape[1]

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        batch = (*next_tensordict.batch_size, self.n_agents)
        group = next_tensordict.get(GROUP, None)
        if group is None:   # the group's batch holds the agents' dimension, as its specs do
            group = TensorDict(batch_size=batch, device=next_tensordict.device)
            next_tensordict.set(GROUP, group)
        group.set("observation", self.agent_observation(next_tensordict.get("observation")))
        for key in ("done", "terminated", "truncated"):
            if key in next_tensordict.keys():
                group.set(key, next_tensordict.get(key).unsqueeze(-2).expand(*batch, 1).clone())
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict = self._call(next_tensordict)
        local = next_tensordict.get("local_distance").unsqueeze(-1)   # (*batch, n_agents, 1)
        action = tensordict.get((GROUP, "action"))
        if self.reward_fn is None:
            reward = -local
        else:
            reward = self.reward_fn(None, action, local)
        terminated = next_tensordict.get((GROUP, "terminated"))
        reward = torch.where(terminated, torch.full_like(reward, self.divergence_penalty), reward.to(torch.float32))
        next_tensordict.set((GROUP, "reward"), reward.float())
        return next_tensordict

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        if (GROUP, "action") in tensordict.keys(True):
            tensordict.set("action", tensordict.get((GROUP, "action")).squeeze(-1))
        return tensordict

    def forward(self, tensordict):
        raise RuntimeError("ActuatorAgents applies to env steps (TransformedEnv), not to stored data")

    # -- specs -------------------------------------------------------------------------------------
    def _group(self, spec: Composite) -> Composite:
        if GROUP not in spec.keys():
            spec[GROUP] = Composite(shape=(*spec.shape, self.n_agents), device=spec.device)
        return spec[GROUP]

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if "local_distance" not in observation_spec.keys():
            raise ValueError("ActuatorAgents needs the env's local distances: build it with local_distance=True")
        obs = observation_spec["observation"]
        if obs.shape[-1] != self.frames * self.n_sensors:
            raise ValueError(f"ActuatorAgents: the observation has {obs.shape[-1]} values, not frames * n_sensors = "
                             f"{self.frames} * {self.n_sensors}; put the transform after CatFrames")
        group = self._group(observation_spec)
        group["observation"] = Unbounded((*observation_spec.shape, self.n_agents, self.width), dtype=obs.dtype,
                                         device=obs.device)
        for key in ("done", "terminated", "truncated"):
            group[key] = Categorical(2, (*observation_spec.shape, self.n_agents, 1), dtype=torch.bool,
                                     device=obs.device)
        return observation_spec

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        self._group(reward_spec)["reward"] = Unbounded((*reward_spec.shape, self.n_agents, 1), dtype=torch.float32,
                                                       device=reward_spec.device)
        return reward_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        actions = input_spec["full_action_spec"]
        inner = actions["action"]
        del actions["action"]
        self._group(actions)["action"] = Bounded(-self.action_bound, self.action_bound,
                                                 (*actions.shape, self.n_agents, 1), dtype=inner.dtype,
                                                 device=inner.device)
        return input_spec


__all__ = ["ActuatorAgents", "GROUP", "agent_inputs", "agent_windows", "sensor_windows"]
