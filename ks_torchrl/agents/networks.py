"""Actor and critic networks of the paper, with layouts taken from the recipe."""
from __future__ import annotations

import torch
from torch import nn
from torchrl.modules import GRUModule, ValueOperator
from tensordict.nn import TensorDictModule, TensorDictSequential

from ..transforms.agents import agent_inputs

ACTIVATIONS = {"swish": nn.SiLU, "silu": nn.SiLU, "tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU,
               "gelu": nn.GELU, "identity": nn.Identity}


def _activation(name: str) -> nn.Module:
    if name not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; valid: {sorted(ACTIVATIONS)}")
    return ACTIVATIONS[name]()


def mlp(n_in: int, hidden, activations, n_out: int) -> nn.Sequential:
    """Linear layers of widths ``hidden``, each followed by its activation, then a linear output."""
    hidden, activations = list(hidden), list(activations)
    if len(hidden) != len(activations):
        raise ValueError(f"{len(hidden)} hidden layers but {len(activations)} activations: {hidden} vs {activations}")
    layers, width = [], n_in
    for h, act in zip(hidden, activations):
        layers += [nn.Linear(width, int(h)), _activation(act)]
        width = int(h)
    layers.append(nn.Linear(width, n_out))
    return nn.Sequential(*layers)


class ScaledTanh(nn.Module):
    """Saturating output ``bound * tanh(x)``: actions in ``(-bound, bound)``."""

    def __init__(self, bound: float):
        super().__init__()
        self.bound = float(bound)

    def forward(self, x):
        return self.bound * torch.tanh(x)

    def extra_repr(self) -> str:
        return f"bound={self.bound}"


class ConcatCritic(nn.Module):
    """``Q(inputs..., action)``: concatenates its inputs and applies an MLP with scalar output."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, *inputs):
        return self.net(torch.cat(inputs, dim=-1))


class CenteredAtTarget(nn.Module):
    r"""Actor :math:`a(o) = b \tanh(f(o) - f(o_T))`: exactly zero at the target's observation :math:`o_T`.

    With a plain actor :math:`b\tanh(f(o))` the target is an equilibrium of the closed loop only
    if :math:`f(o_T) = 0` holds exactly, which training never achieves: the policy then holds
    the plant at a nearby forced steady state, at a small distance from the target (measured:
    0.02-0.08 RMS for the KS targets). Subtracting :math:`f(o_T)` makes the target an exact
    equilibrium of the closed loop for any weights, as a linear feedback :math:`-K(y - y_T)`
    is; what is learned is only how to get there and how to stabilise it.
    """

    def __init__(self, body: nn.Module, bound: float, center: torch.Tensor):
        super().__init__()
        self.body, self.out = body, ScaledTanh(bound)
        self.register_buffer("center", torch.as_tensor(center, dtype=torch.float32))

    def forward(self, o):
        return self.with_hidden(o)[0]

    def with_hidden(self, o, at: int | None = None):
        """The action and, with ``at``, the activations entering the body's layer ``at`` at ``o``
        (``None`` without), from the one pass of the body."""
        # one pass of the body over the batch and the target's observation together (one
        # matrix product per layer instead of two)
        flat = o.reshape(-1, o.shape[-1])
        x = torch.cat([flat, self.center.to(flat.dtype).expand(1, -1)])
        hidden = None if at is None else self.body[:at](x)
        y = self.body(x) if at is None else self.body[at:](hidden)
        action = self.out(y[:-1] - y[-1:]).reshape(*o.shape[:-1], -1)
        return action, None if at is None else hidden[:-1].reshape(*o.shape[:-1], -1)


def make_actor_net(n_obs: int, n_act: int, hidden=(128, 64), activations=("swish", "tanh"),
                   bound: float = 0.5, center=None) -> nn.Module:
    r"""The paper's actor :math:`4 \to 128\ (\mathrm{swish}) \to 64\ (\tanh) \to 4`, saturated by :math:`0.5\tanh`.

    ``center``: the target's observation, for an actor that is exactly zero there
    (:class:`CenteredAtTarget`).
    """
    net = mlp(n_obs, hidden, activations, n_act)
    if center is not None:
        return CenteredAtTarget(net, bound, center)
    net.append(ScaledTanh(bound))
    return net


class StateHead(nn.Module):
    r"""An auxiliary head on an actor network (:func:`make_actor_net`): a linear map from the
    activations of its last hidden layer to the deviation of the full state from the target's,
    :math:`\hat v(o) - v_T = W\,\phi(o) + c`. Trained beside the actor's own loss (the distill
    stage's ``distill.state_head``), it asks the shared layers to carry what they can of the state;
    the actor's output does not read it, and a policy file holds the actor alone."""

    def __init__(self, actor_net: nn.Module, n_state: int):
        super().__init__()
        body = actor_net.body if isinstance(actor_net, CenteredAtTarget) else actor_net
        linears = [m for m in body if isinstance(m, nn.Linear)]
        if len(linears) < 2:
            raise ValueError("StateHead: the actor network has no hidden layer to read")
        last = max(i for i, m in enumerate(body) if isinstance(m, nn.Linear))
        # the actor's layers (shared, not copied): the head reads them, so its loss trains them
        self.trunk, self.rest, self.actor_net, self.last = [body[:last]], [body[last:]], [actor_net], last
        self.linear = nn.Linear(linears[-1].in_features, int(n_state))

    def forward(self, o):
        return self.linear(self.trunk[0](o))

    def with_action(self, o):
        """``(actor_net(o), self(o))`` from one pass of the shared layers (the regression's cost
        once, not twice); the action is the actor network's own, to the last bit."""
        net = self.actor_net[0]
        if isinstance(net, CenteredAtTarget):
            action, hidden = net.with_hidden(o, self.last)
        else:
            hidden = self.trunk[0](o)
            action = self.rest[0](hidden)
        return action, self.linear(hidden)


def make_actor(n_obs, n_act, hidden=(128, 64), activations=("swish", "tanh"), bound=0.5,
               in_keys=("observation",), center=None) -> TensorDictModule:
    return TensorDictModule(make_actor_net(n_obs, n_act, hidden, activations, bound, center),
                            in_keys=list(in_keys), out_keys=["action"])


class _SharedAgents(nn.Module):
    """What the local nets share: one ``MultiAgentMLP`` (parameters shared by every agent, one
    activation for its hidden layers) to one value per agent; their state dicts hold its parameters only.

    TorchRL's losses make the critic functional, after which the ``MultiAgentMLP``'s parameter-free
    template (``_empty_net``) shows in its state dict; a freshly built net has none. Those entries
    are dropped when a state dict is saved or loaded, so a policy file loads into a new net.
    """

    def __init__(self, n_agents: int, n_in: int, hidden, activations):
        super().__init__()
        from torchrl.modules import MultiAgentMLP
        hidden, activations = [int(h) for h in hidden], list(activations)
        if len(set(activations)) != 1 or len(activations) != len(hidden):
            raise ValueError(f"a local net takes one activation for its {len(hidden)} hidden layers, got {activations}")
        if activations[0] not in ACTIVATIONS:
            raise ValueError(f"unknown activation {activations[0]!r}; valid: {sorted(ACTIVATIONS)}")
        self.net = MultiAgentMLP(int(n_in), 1, int(n_agents), centralized=False, share_params=True,
                                 num_cells=hidden, activation_class=ACTIVATIONS[activations[0]])
        self._register_state_dict_hook(lambda module, state_dict, prefix, meta: _drop_template(state_dict, prefix))
        self._register_load_state_dict_pre_hook(lambda state_dict, prefix, *args: _drop_template(state_dict, prefix))


def _drop_template(state_dict, prefix: str) -> dict:
    for key in [k for k in state_dict if k.startswith(prefix) and "_empty_net." in k]:
        del state_dict[key]
    return state_dict


class LocalActorNet(_SharedAgents):
    r"""One small actor shared by every actuator: TorchRL's ``MultiAgentMLP`` (``share_params=True``,
    ``centralized=False``) from each agent's window ``(*batch, n_agents, n_in)`` to its amplitude
    ``(*batch, n_agents, 1)``, saturated by ``bound * tanh``. The weights do not depend on the agent
    count: :meth:`at` rebuilds the net for another count (another plant size) with the same weights.

    Examples:
        >>> net = LocalActorNet(8, 4, hidden=[6], activations=["tanh"])
        >>> net(torch.zeros(3, 8, 4)).shape, net.at(20)(torch.zeros(3, 20, 4)).shape
        (torch.Size([3, 8, 1]), torch.Size([3, 20, 1]))
    """

    def __init__(self, n_agents: int, n_in: int, hidden=(6,), activations=("tanh",), bound: float = 0.5,
                 center: torch.Tensor | None = None):
        super().__init__(n_agents, n_in, hidden, activations)
        self.shape = (int(n_in), list(hidden), list(activations), float(bound))
        self.squash = ScaledTanh(bound)
        # centred (network.center_actor): each agent's input at the target, (n_agents, n_in); the
        # plant's, not the weights' (not in the state dict: a policy carried to another plant is
        # centred on that plant's target)
        self.register_buffer("center", None if center is None else torch.as_tensor(center, dtype=torch.float32),
                             persistent=False)

    @property
    def n_agents(self) -> int:
        return self.net.n_agents

    def forward(self, o: torch.Tensor) -> torch.Tensor:
        """``bound tanh(f(o_i))``, or centred ``bound tanh(f(o_i) - f(o_i^T))``: then exactly zero at the
        target for any weights (as :class:`CenteredAtTarget` is for the dense actor), agent by agent."""
        y = self.net(o)
        if self.center is not None:
            y = y - self.net(self.center.to(o.dtype))
        return self.squash(y)

    def at(self, n_agents: int, center: torch.Tensor | None = None) -> "LocalActorNet":
        """The same actor for ``n_agents`` agents (``MultiAgentMLP`` checks its count): the weights
        copied, centred on ``center`` (that plant's agents' inputs at its target) where given."""
        n_in, hidden, activations, bound = self.shape
        other = LocalActorNet(n_agents, n_in, hidden, activations, bound, center=center)
        other.load_state_dict(self.state_dict())
        return other


class AgentsPolicy(nn.Module):
    """A local actor as a module on the plant's readings, ``(*batch, frames * n_sensors) ->
    (*batch, n_actuators)``: each actuator's window (the ``windows`` and ``frames`` of an
    :class:`~ks_torchrl.transforms.ActuatorAgents`, with its ``setpoint`` where it has one) through
    the shared net, one amplitude each (:meth:`of` takes them from the transform). What
    :func:`~ks_torchrl.plant.closed_loop` calls, so that the model-based stages (APG) train a local
    policy; its parameters are the net's.

    Examples:
        >>> from ks_torchrl.envs import KuramotoSivashinskyEnv
        >>> from ks_torchrl.transforms import ActuatorAgents
        >>> plant = KuramotoSivashinskyEnv(target="E0", n_actuators=8, n_sensors=8).plant
        >>> agents = ActuatorAgents.for_plant(plant, window=2)
        >>> policy = AgentsPolicy(agents.windows, agents.frames, agents.n_sensors, LocalActorNet(8, 2))
        >>> policy(torch.zeros(3, 8)).shape
        torch.Size([3, 8])
    """

    def __init__(self, windows: torch.Tensor, frames: int, n_sensors: int, net: "LocalActorNet",
                 setpoint: torch.Tensor | None = None):
        super().__init__()
        self.register_buffer("windows", torch.as_tensor(windows, dtype=torch.long).clone())
        self.register_buffer("setpoint", None if setpoint is None else torch.as_tensor(setpoint).float().clone())
        self.frames, self.n_sensors, self.net = int(frames), int(n_sensors), net

    @classmethod
    def of(cls, agents, net: "LocalActorNet") -> "AgentsPolicy":
        """The policy of ``net`` on the layout of ``agents`` (an ``ActuatorAgents``)."""
        return cls(agents.windows, agents.frames, agents.n_sensors, net, agents.setpoint)

    def forward(self, o: torch.Tensor) -> torch.Tensor:
        return self.net(agent_inputs(o, self.windows, self.frames, self.n_sensors, self.setpoint)).squeeze(-1)


def make_local_actor(n_agents: int, n_in: int, hidden=(6,), activations=("tanh",), bound: float = 0.5,
                     group: str = "agents", center: torch.Tensor | None = None) -> TensorDictModule:
    """The local actor (:class:`LocalActorNet`, centred on ``center`` where given) reading
    ``(group, "observation")`` and writing ``(group, "action")``, the keys of
    :class:`~ks_torchrl.transforms.ActuatorAgents`."""
    return TensorDictModule(LocalActorNet(n_agents, n_in, hidden, activations, bound, center=center),
                            in_keys=[(group, "observation")], out_keys=[(group, "action")])


class LocalCriticNet(_SharedAgents):
    r"""One critic shared by every actuator: TorchRL's ``MultiAgentMLP`` from each agent's window and
    own amplitude (and, with ``n_state > 0``, the full state beside them) to its
    :math:`Q_i` ``(*batch, n_agents, 1)``: the independent-DDPG critic of the agent's local reward."""

    def __init__(self, n_agents: int, n_in: int, hidden=(64, 64), activations=("swish", "swish"), n_state: int = 0):
        super().__init__(n_agents, int(n_in) + 1 + int(n_state), hidden, activations)
        self.n_state = int(n_state)

    def forward(self, observation: torch.Tensor, action: torch.Tensor, state: torch.Tensor | None = None):
        parts = [observation, action.to(observation.dtype)]
        if self.n_state:
            parts.append(state.to(observation.dtype).unsqueeze(-2).expand(*observation.shape[:-1], self.n_state))
        return self.net(torch.cat(parts, -1))


def make_local_critic(n_agents: int, n_in: int, hidden=(64, 64), activations=("swish", "swish"), n_state: int = 0,
                      group: str = "agents") -> TensorDictModule:
    """The local critic (:class:`LocalCriticNet`) reading the group's observation and action (and
    ``"state"`` with ``n_state``), writing ``(group, "state_action_value")``."""
    keys = [(group, "observation"), (group, "action")] + (["state"] if n_state else [])
    return TensorDictModule(LocalCriticNet(n_agents, n_in, hidden, activations, n_state), in_keys=keys,
                            out_keys=[(group, "state_action_value")])


class Offset(nn.Module):
    """``o - o_T``: the readings as deviations from the target's."""

    def __init__(self, center: torch.Tensor):
        super().__init__()
        self.register_buffer("center", torch.as_tensor(center, dtype=torch.float32))

    def forward(self, o):
        return o - self.center.to(o.dtype)


class Concat(nn.Module):
    """``cat(inputs, -1)``."""

    def forward(self, *inputs):
        return torch.cat(inputs, dim=-1)


class MemoryActor(TensorDictSequential):
    r"""A recurrent actor: TorchRL's :class:`~torchrl.modules.GRUModule` carries a memory
    :math:`h_k` of the readings along the closed loop, and the action reads the memory and the
    latest input, :math:`a_k = b\tanh(f(h_k, o_k) - f(0, o_T))`, with

    .. math:: h_k = \mathrm{GRU}(h_{k-1},\ o_k - o_T),\qquad h = 0 \text{ at an episode's start}

    (``"is_init"``, set by the env's ``InitTracker``). Centred (``center``: the target's input
    :math:`o_T`), the GRU has no biases, so :math:`h = 0` is a fixed point of the memory at the
    target's readings, and the action there is exactly zero: the target stays an exact equilibrium of
    the closed loop, memory included. Without ``center`` the GRU has its biases and the head is a
    plain :math:`b\tanh(f(h, o))`.

    The memory is ``"recurrent_state"`` ``(1, memory_size)``, written as
    ``("next", "recurrent_state")``; the head reads ``"features"`` (the memory and the input side by
    side), which is where parameter noise perturbs it (:attr:`head`, :attr:`features_key`); :meth:`make_tensordict_primer` is the env's transform that
    declares it (:func:`~ks_torchrl.envs.make.make_env` appends the same one from the recipe).
    ``set_recurrent_mode(True)`` (TorchRL's) runs it over whole sequences ``(B, T, ...)``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> actor = MemoryActor(4, 4, memory_size=8, center=torch.ones(4))
        >>> td = TensorDict(observation=torch.ones(2, 4), recurrent_state=torch.zeros(2, 1, 8),
        ...                 is_init=torch.ones(2, 1, dtype=torch.bool), batch_size=[2])
        >>> out = actor(td)
        >>> out["action"].abs().max().item(), out["next", "recurrent_state"].abs().max().item()
        (0.0, 0.0)
    """

    def __init__(self, n_obs: int, n_act: int, memory_size: int = 64, hidden=(128, 64),
                 activations=("swish", "tanh"), bound: float = 0.5, center=None, in_key: str = "observation"):
        centred = center is not None
        gru = GRUModule(input_size=n_obs, hidden_size=int(memory_size), bias=not centred,
                        in_keys=["memory_input", "recurrent_state", "is_init"],
                        out_keys=["memory", ("next", "recurrent_state")])
        body = mlp(int(memory_size) + n_obs, hidden, activations, n_act)
        if centred:
            center = torch.as_tensor(center, dtype=torch.float32)
            offset = Offset(center)
            head = CenteredAtTarget(body, bound, torch.cat([torch.zeros(int(memory_size)), center]))
        else:
            offset, head = nn.Identity(), body.append(ScaledTanh(bound))
        super().__init__(TensorDictModule(offset, in_keys=[in_key], out_keys=["memory_input"]), gru,
                         TensorDictModule(Concat(), in_keys=["memory", in_key], out_keys=[self.features_key]),
                         TensorDictModule(head, in_keys=[self.features_key], out_keys=["action"]),
                         selected_out_keys=["action", ("next", "recurrent_state")])
        self.memory_size = int(memory_size)

    features_key = "features"

    @property
    def head(self) -> nn.Module:
        """The network from the features to the action."""
        return self.module[3].module

    def memory(self) -> TensorDictSequential:
        """The memory's step alone: the offset input and the GRU (what a burn-in runs)."""
        return TensorDictSequential(*self.module[:2])

    def features(self) -> TensorDictSequential:
        """The part before the head: the memory's step and the features (written beside the action)."""
        return TensorDictSequential(*self.module[:3])

    @property
    def gru(self) -> GRUModule:
        return self.module[1]

    def step(self, o: torch.Tensor, memory: torch.Tensor):
        """One step on plain tensors: the input ``o`` ``(B, n_obs)`` and the memory ``(B, 1, H)`` ->
        ``(action, memory)``, the same function as the TensorDict call (for the closed loop of
        :func:`~ks_torchrl.plant.closed_loop`, which backpropagates through it)."""
        x = self.module[0].module(o)
        out, h = self.gru.gru(x.unsqueeze(1), memory.transpose(0, 1).contiguous())
        return self.head(torch.cat([out[:, 0], o], dim=-1)), h.transpose(0, 1)

    def sequence_features(self, o: torch.Tensor) -> torch.Tensor:
        """The head's input along whole sequences ``o`` ``(B, T, n_obs)``, the memory from zero at
        ``T = 0``: the GRU over the sequence, the same function as :meth:`step` step by step."""
        out, _ = self.gru.gru(self.module[0].module(o), o.new_zeros(1, o.shape[0], self.memory_size))
        return torch.cat([out, o], dim=-1)

    def initial_memory(self, batch: int, device=None) -> torch.Tensor:
        return torch.zeros(batch, 1, self.memory_size, device=device)

    def make_tensordict_primer(self):
        """TorchRL's primer of the memory (``"recurrent_state"``), for an env that runs this actor."""
        return self.gru.make_tensordict_primer()


class RecurrentPolicy(nn.Module):
    """A :class:`MemoryActor` as a module on plain tensors, ``(input, memory) -> (action, memory)``:
    what :func:`~ks_torchrl.plant.closed_loop` calls with ``memory=`` (its parameters are the actor's)."""

    def __init__(self, actor: MemoryActor):
        super().__init__()
        self.actor = actor

    def forward(self, o, memory):
        return self.actor.step(o, memory)

    def initial_memory(self, batch: int, device=None) -> torch.Tensor:
        return self.actor.initial_memory(batch, device)


class MemoryAtRest(nn.Module):
    """A :class:`MemoryActor`'s action with its memory at rest (``h = 0``), on the input alone:
    ``o -> head(0, o)``. A feed-forward stand-in for the actor where a function of the input alone
    is needed (SHAC's value from a DDPG critic, :class:`~ks_torchrl.agents.shac.CriticAsValue`);
    at the target's input it is the actor's zero action."""

    def __init__(self, actor: MemoryActor):
        super().__init__()
        self.actor = actor

    def forward(self, o):
        rest = o.new_zeros(*o.shape[:-1], self.actor.memory_size)
        return self.actor.head(torch.cat([rest, o], dim=-1))


def make_critic(n_in: int, n_act: int, hidden=(256, 128), activations=("swish", "swish"),
                in_keys=("observation",)) -> ValueOperator:
    r"""The paper's critic :math:`(4 + 4) \to 256\ (\mathrm{swish}) \to 128\ (\mathrm{swish}) \to 1`."""
    return ValueOperator(ConcatCritic(mlp(n_in + n_act, hidden, activations, 1)),
                         in_keys=[*in_keys, "action"], out_keys=["state_action_value"])
