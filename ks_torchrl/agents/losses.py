"""DDPG's and TD3's objectives from TorchRL, with the two changes the recipes need, and the target update."""
from __future__ import annotations

import torch
from omegaconf import DictConfig
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.transforms import BurnInTransform
from torchrl.modules import set_recurrent_mode
from torchrl.objectives import DDPGLoss, SoftUpdate, TD3Loss, ValueEstimators

from ..envs.make import local_policy


class ForeachSoftUpdate(SoftUpdate):
    r"""TorchRL's :class:`~torchrl.objectives.SoftUpdate` with the update of all parameters in one
    ``torch._foreach_lerp_`` call: :math:`\theta' \leftarrow \theta' + \tau(\theta - \theta')`.

    Same pairs of parameters, same rule, same state dict; ``SoftUpdate.step`` loops in Python
    over the parameters (one ``lerp_`` and a TensorDict look-up each), which measured 404 us a
    step for the default networks against 25 us for this (``ks-torchrl bench train``, 2-core Xeon),
    more than a tenth of a whole update.
    """

    def _pairs(self):
        pairs = self.__dict__.get("_foreach_pairs")
        if pairs is None:
            keys = list(self._sources.keys(True, True))
            target = [self._targets.get(("target_" + k[0], *k[1:]) if isinstance(k, tuple) else "target_" + k)
                      for k in keys]
            pairs = self.__dict__["_foreach_pairs"] = ([self._sources.get(k) for k in keys], target)
        return pairs

    def step(self) -> None:
        if not self.initialized:
            raise RuntimeError(f"{type(self).__name__} must be initialized (init_()) before step()")
        sources, targets = self._pairs()
        with torch.no_grad():
            torch._foreach_lerp_(targets, sources, 1 - self.eps)


class MemoryBurnIn(BurnInTransform):
    """TorchRL's :class:`~torchrl.envs.transforms.BurnInTransform` over a
    :class:`~ks_torchrl.agents.networks.MemoryActor`'s memory, for sequences ``(B, T)`` of the replay
    buffer: the first ``burn_in`` steps run the memory with today's weights (no gradient) from the
    memory stored at collection, and are dropped; the first kept step starts from that memory.

    TorchRL's transform refreshes the memory the step reads (``"recurrent_state"``) and leaves
    the stored one after it (``("next", "recurrent_state")``), from which the loss's next-step
    actor starts its sequence: the two would disagree. This also recomputes that one, by one more
    step of the memory, so that the next-step actions follow from the same refreshed memory.
    """

    def __init__(self, actor, burn_in: int):
        memory = actor.memory()
        super().__init__([memory], burn_in, out_keys=["recurrent_state"])
        self.memory = memory

    def forward(self, tensordict):
        if self.burn_in == 0:
            return tensordict
        with set_recurrent_mode(True):
            out = super().forward(tensordict)
            with torch.no_grad():
                first = self.memory(out[..., :1].exclude("next").clone())
        out.get("next").get("recurrent_state")[:, 0] = first.get(("next", "recurrent_state"))[:, 0]
        return out


def stored_keys(loss, n_steps: int = 1) -> list:
    """The keys a replay-buffer row needs: what the loss and its value estimator read.

    ``("next", "action")`` is recomputed by the target actor and ``priority_weight`` is written
    by the prioritized sampler, so neither is stored; with ``n_steps > 1``, ``steps_to_next_obs``
    is kept for the n-step targets (the TD(0) estimator discounts by ``gamma ** steps_to_next_obs``).
    """
    recomputed = (("next", "action"), ("next", "agents", "action"), "priority_weight")   # a local policy's too
    keys = [k for k in loss.in_keys if k not in recomputed]
    return keys + (["steps_to_next_obs"] if n_steps > 1 else [])


class _CarryKeys(TensorDictModuleBase):
    """``module`` that also lists ``extra`` among its in_keys (it reads only its own): a loss that
    selects the actor's inputs before calling it then keeps ``extra`` for the critic."""

    def __init__(self, module, extra):
        super().__init__()
        self.module = module
        self.in_keys = [*module.in_keys, *[k for k in extra if k not in module.in_keys]]
        self.out_keys = list(module.out_keys)

    def forward(self, tensordict):
        return self.module(tensordict)


class AsymmetricTD3Loss(TD3Loss):
    """TorchRL's :class:`~torchrl.objectives.TD3Loss` with a critic that sees more than the actor.

    ``TD3Loss`` selects only the actor's in_keys before the actor's pass (for the actor loss and
    for the target action at the next state) and hands that selection to the Q-networks, so a
    critic reading ``state`` besides ``observation`` (the asymmetric actor-critic of the
    recipes) gets no state; TorchRL's ``DDPGLoss`` keeps such keys (``value_exclusive_keys``).
    This subclass changes only that: the actor is wrapped so that its in_keys also list the
    critic's exclusive inputs, which then survive the selection. The actor's parameters, the
    clipped double-Q targets, the target-policy smoothing and the delayed actor are TD3Loss's
    own. The critic's parameters appear in the loss as ``qvalue_network_params``, the actor's as
    ``actor_network_params.module.*``.
    """

    def __init__(self, actor_network, qvalue_network, **kwargs):
        exclusive = [k for k in qvalue_network.in_keys if k not in actor_network.in_keys
                     and k not in actor_network.out_keys]
        super().__init__(_CarryKeys(actor_network, exclusive), qvalue_network, **kwargs)


def make_loss(cfg: DictConfig, actor, critic, env):
    spec, local = cfg.loss, local_policy(cfg)
    if spec.algorithm == "td3":
        action_spec = env.full_action_spec_unbatched[("agents", "action")] if local else env.action_spec_unbatched
        loss = AsymmetricTD3Loss(actor, critic, action_spec=action_spec, num_qvalue_nets=2,
                       policy_noise=spec.td3_policy_noise, noise_clip=spec.td3_noise_clip, loss_function=spec.loss_function)
    else:
        loss = DDPGLoss(actor, critic, loss_function=spec.loss_function, delay_actor=True, delay_value=True)
    if local:   # each agent's reward, flags and value (independent DDPG)
        loss.set_keys(reward=("agents", "reward"), done=("agents", "done"), terminated=("agents", "terminated"),
                      state_action_value=("agents", "state_action_value"))
    loss.make_value_estimator(ValueEstimators.TD0, gamma=spec.gamma)
    return loss, ForeachSoftUpdate(loss, tau=spec.tau)


__all__ = ["AsymmetricTD3Loss", "ForeachSoftUpdate", "MemoryBurnIn", "make_loss", "stored_keys"]
