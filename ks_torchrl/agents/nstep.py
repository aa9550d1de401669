r"""n-step returns for the replay buffer, on TorchRL's :class:`~torchrl.data.postprocs.MultiStep`.

A transition :math:`(o_t, a_t)` is stored with the discounted sum of the next ``n`` rewards
:math:`R_t^{(n)} = \sum_{k<n} \gamma^k r_{t+k}`, the observation ``n`` steps later and
``steps_to_next_obs = n``, which TorchRL's TD(0) estimator reads to bootstrap with
:math:`\gamma^n Q'(o_{t+n}, \mu'(o_{t+n}))`. The sum stops at the end of an episode and at the
end of the collected batch (``steps_to_next_obs`` is then smaller), so the target is never
mixed across episodes. Value information travels ``n`` control steps per update instead of one:
the approach to a target from the attractor takes 40-200 control steps.

What this class adds to ``MultiStep``: the ``("next", "terminated")`` flag is moved with the
next observation. ``MultiStep`` shifts every ``"next"`` entry except the done flags, so a
window that ends on a divergence would otherwise bootstrap from the diverged state.
"""
from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.data.postprocs import MultiStep

_CARRIED = "_nstep_terminated"


class NStepReturns(MultiStep):
    """``MultiStep(gamma, n_steps)`` for batches shaped ``(*plants, time)``, terminal flag carried along.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> T = 5
        >>> td = TensorDict({"obs": torch.arange(T).float().unsqueeze(-1),
        ...     "next": {"obs": torch.arange(1, T + 1).float().unsqueeze(-1), "reward": torch.ones(T, 1),
        ...              "done": torch.zeros(T, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(T, 1, dtype=torch.bool)}}, [T])
        >>> out = NStepReturns(gamma=0.5, n_steps=3)(td)
        >>> out["next", "reward"][:, 0].tolist()   # 1 + 0.5 + 0.25, cut at the batch end
        [1.75, 1.75, 1.75, 1.5, 1.0]
        >>> out["steps_to_next_obs"].tolist(), out["next", "obs"][:, 0].tolist()
        ([3, 3, 3, 2, 1], [3.0, 4.0, 5.0, 5.0, 5.0])
    """

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = tensordict.clone(False)
        tensordict.set(("next", _CARRIED), tensordict.get(("next", "terminated")).clone())
        out = super().forward(tensordict)
        out.set(("next", "terminated"), out.get(("next", _CARRIED)))
        del out["next", _CARRIED]
        # MultiStep's own bookkeeping that TorchRL's TD(0) estimator does not read
        return out.exclude("gamma", "nonterminal")
