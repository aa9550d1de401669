r"""Adaptive parameter-space exploration noise (Plappert et al. 2018), per plant of a batched env.

TorchRL has no parameter-noise explorer, so it is written here, as a TensorDict module.
Each plant :math:`b` acts with its own perturbed copy of the actor,
:math:`\pi(s \mid \omega + \sigma \varepsilon_b)`, :math:`\varepsilon_b \sim \mathcal{N}(0, I)`;
the noise is resampled for a plant at each of its episode starts (``is_init``, from TorchRL's
``InitTracker``) and every ``resample_every`` of its steps. The scale :math:`\sigma` adapts
so that the action perturbation it causes has a target standard deviation :math:`\delta`
(the paper's N1, "damped to a desired standard deviation of the resulting action"):

.. math:: d = \sqrt{\langle (\pi(s \mid \omega + \sigma\varepsilon) - \pi(s \mid \omega))^2 \rangle_{s, b, i}},
   \qquad \sigma \leftarrow \sigma \alpha \text{ if } d < \delta, \quad \sigma / \alpha \text{ otherwise}.

:math:`\delta` can be annealed linearly from ``target_std`` to ``target_std_end`` over
``anneal_steps`` calls of :meth:`adapt`, which damps N1 while the OU noise (N2) keeps exploring
near the converged policy. The perturbed copies are evaluated in one call with
:func:`torch.func.vmap` over :func:`torch.func.functional_call`.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torch.func import functional_call, vmap


class ParameterNoiseActor(TensorDictModuleBase):
    """Perturbed-parameter copy of ``actor_net`` for each plant, with adaptive scale.

    Examples:
        >>> from torchrl.envs import InitTracker, TransformedEnv
        >>> from ks_torchrl.agents.networks import make_actor_net
        >>> from ks_torchrl.envs import KuramotoSivashinskyEnv
        >>> env = TransformedEnv(KuramotoSivashinskyEnv(batch_size=[8]), InitTracker())
        >>> explorer = ParameterNoiseActor(make_actor_net(4, 4), env.batch_size, target_std=0.2)
        >>> td = env.rollout(10, explorer)
        >>> distance = explorer.adapt(td["observation"].transpose(0, 1))  # (steps, plants, 4)
        >>> bool(explorer.sigma > 0.05)   # grew: the perturbation was below the target std
        True
    """

    def __init__(self, actor_net: nn.Module, batch_shape, in_key="observation", out_key="action",
                 init_std: float = 0.05, target_std: float = 0.1, target_std_end: float | None = None,
                 anneal_steps: int = 0, adapt_factor: float = 1.05, resample_every: int = 50,
                 is_init_key="is_init", seed: int = 0):
        super().__init__()
        if not init_std > 0 or not target_std >= 0:
            raise ValueError(f"init_std must be > 0 and target_std >= 0, got {init_std!r}, {target_std!r}")
        if not adapt_factor > 1:
            raise ValueError(f"adapt_factor must be > 1, got {adapt_factor!r}")
        self.actor_net = actor_net
        self.in_keys = [in_key, is_init_key]
        self.out_keys = [out_key]
        self.in_key, self.out_key, self.is_init_key = in_key, out_key, is_init_key
        self.batch_shape = torch.Size(batch_shape)
        self.n_plants = max(1, self.batch_shape.numel())
        self.target_std_start = float(target_std)
        self.target_std_end = float(target_std if target_std_end is None else target_std_end)
        self.anneal_steps = int(anneal_steps)
        self.adapt_factor = float(adapt_factor)
        self.resample_every = int(resample_every)
        self.generator = torch.Generator().manual_seed(seed)
        self.register_buffer("sigma", torch.tensor(float(init_std)))
        self.register_buffer("adapt_calls", torch.tensor(0))
        self.register_buffer("last_distance", torch.tensor(float("nan")))
        self.register_buffer("steps_since_resample", torch.zeros(self.n_plants, dtype=torch.long))
        self._names = [n for n, _ in actor_net.named_parameters()]
        self.noise = nn.ParameterList()  # unit Gaussian noise per plant, shapes (n_plants, *p.shape)
        for _, p in actor_net.named_parameters():
            self.noise.append(nn.Parameter(torch.zeros(self.n_plants, *p.shape), requires_grad=False))
        self.resample(torch.ones(self.n_plants, dtype=torch.bool))

    @property
    def target_std(self) -> float:
        if self.anneal_steps <= 0:
            return self.target_std_start
        frac = min(1.0, float(self.adapt_calls) / self.anneal_steps)
        return self.target_std_start + frac * (self.target_std_end - self.target_std_start)

    @torch.no_grad()
    def resample(self, mask: torch.Tensor) -> None:
        """Draw fresh unit noise for the plants in ``mask`` (shape ``(n_plants,)``)."""
        idx = torch.nonzero(mask.reshape(-1).cpu()).reshape(-1)
        if idx.numel() == 0:
            return
        for eps in self.noise:
            fresh = torch.randn((idx.numel(), *eps.shape[1:]), generator=self.generator)
            eps.data[idx.to(eps.device)] = fresh.to(eps.device, eps.dtype)
        self.steps_since_resample[idx.to(self.steps_since_resample.device)] = 0

    def _perturbed(self, obs: torch.Tensor) -> torch.Tensor:
        """Each plant's perturbed actor on ``obs`` (``(..., n_plants, n_obs)``): one vmap over the plants,
        each copy on all of its plant's rows."""
        params = {n: p.detach() for n, p in self.actor_net.named_parameters()}
        perturbed = {n: params[n].unsqueeze(0) + self.sigma * eps for n, eps in zip(self._names, self.noise)}
        per_plant = obs.reshape(-1, self.n_plants, obs.shape[-1]).transpose(0, 1)   # (n_plants, rows, n_obs)

        def one(prm, x):
            return functional_call(self.actor_net, prm, (x,))

        out = vmap(one)(perturbed, per_plant)                                       # (n_plants, rows, n_act)
        return out.transpose(0, 1).reshape(*obs.shape[:-1], -1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        is_init = tensordict.get(self.is_init_key, None)
        due = self.steps_since_resample >= self.resample_every if self.resample_every > 0 else \
            torch.zeros_like(self.steps_since_resample, dtype=torch.bool)
        if is_init is not None:
            due = due | is_init.reshape(-1).to(due.device)
        self.resample(due)
        self.steps_since_resample += 1
        with torch.no_grad():
            tensordict.set(self.out_key, self._perturbed(tensordict.get(self.in_key)))
        return tensordict

    @torch.no_grad()
    def adapt(self, observations: torch.Tensor) -> float:
        """Adapt ``sigma`` from the action distance on ``observations`` (``(..., n_plants, n_obs)``); returns it."""
        obs = observations.reshape(-1, self.n_plants, observations.shape[-1])
        clean = self.actor_net(obs)
        noisy = self._perturbed(obs)
        distance = float((noisy - clean).pow(2).mean().sqrt())
        if distance < self.target_std:
            self.sigma.mul_(self.adapt_factor)
        else:
            self.sigma.div_(self.adapt_factor)
        self.adapt_calls += 1
        self.last_distance.fill_(distance)
        return distance
