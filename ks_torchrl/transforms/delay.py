"""Observation and action delays with per-plant FIFOs that respect partial resets."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

from ._mask import reset_mask


def _check_delay(delay) -> int:
    if not (isinstance(delay, int) and delay >= 0):
        raise ValueError(f"delay must be a non-negative integer number of control steps, got {delay!r}")
    return delay


class ObservationDelay(Transform):
    r"""The policy sees the observation from ``delay`` control steps ago: :math:`\tilde y_t = y_{t-k}`.

    Each plant keeps a FIFO of its last ``delay + 1`` observations. At a reset the FIFO of each
    reset plant is filled with its *new* initial observation (so nothing leaks from the old
    episode): for the first ``delay`` steps after a reset the policy sees that initial value.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from ks_torchrl.envs import KuramotoSivashinskyEnv
        >>> env = TransformedEnv(KuramotoSivashinskyEnv(batch_size=[2]), ObservationDelay(2))
        >>> env.rollout(4)["next", "observation"].shape
        torch.Size([2, 4, 4])
    """

    def __init__(self, delay: int, in_keys=("observation",), out_keys=None):
        in_keys = list(in_keys)
        super().__init__(in_keys=in_keys, out_keys=list(out_keys) if out_keys is not None else in_keys)
        self.delay = _check_delay(delay)
        self._fifo: dict = {}

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        batch = self.parent.batch_size if self.parent is not None else tensordict_reset.batch_size
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            obs = tensordict_reset.get(in_key)
            fresh = obs.unsqueeze(-2).expand(*obs.shape[:-1], self.delay + 1, obs.shape[-1]).clone()
            fifo = self._fifo.get(in_key)
            if fifo is None or fifo.shape != fresh.shape:
                fifo = fresh
            else:
                mask = reset_mask(tensordict, batch, obs.device)
                fifo = torch.where(mask[..., None, None], fresh, fifo)
            self._fifo[in_key] = fifo
            tensordict_reset.set(out_key, fifo[..., 0, :].clone())
        return tensordict_reset

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            obs = next_tensordict.get(in_key)
            fifo = self._fifo.get(in_key)
            if fifo is None:
                raise RuntimeError("ObservationDelay: step before reset; call env.reset() first")
            fifo = torch.cat([fifo[..., 1:, :], obs.unsqueeze(-2)], dim=-2)
            self._fifo[in_key] = fifo
            next_tensordict.set(out_key, fifo[..., 0, :].clone())
        return next_tensordict

    def forward(self, tensordict):
        raise RuntimeError("ObservationDelay is stateful and applies to env steps only, not to stored data")


class ActionDelay(Transform):
    r"""The plant applies the action chosen ``delay`` control steps ago: :math:`\tilde a_t = a_{t-k}`.

    Each plant keeps a FIFO of its last ``delay`` actions. After a reset the FIFO of each reset
    plant is zero (actuators off) until it has been filled by ``delay`` new actions; the
    data still record the action the policy chose.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from ks_torchrl.envs import KuramotoSivashinskyEnv
        >>> env = TransformedEnv(KuramotoSivashinskyEnv(batch_size=[2]), ActionDelay(1))
        >>> env.rollout(3)["action"].shape
        torch.Size([2, 3, 4])
    """

    def __init__(self, delay: int, action_key="action"):
        super().__init__(in_keys=[], out_keys=[])
        self.delay = _check_delay(delay)
        self.action_key = action_key
        self._fifo = None

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if self.delay == 0:
            return tensordict_reset
        spec = self.parent.full_action_spec[self.action_key]
        zeros = torch.zeros(*spec.shape[:-1], self.delay, spec.shape[-1], dtype=spec.dtype, device=spec.device)
        if self._fifo is None or self._fifo.shape != zeros.shape:
            self._fifo = zeros
        else:
            mask = reset_mask(tensordict, self.parent.batch_size, zeros.device)
            self._fifo = torch.where(mask[..., None, None], zeros, self._fifo)
        return tensordict_reset

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.delay == 0:
            return tensordict
        if self._fifo is None:
            raise RuntimeError("ActionDelay: step before reset; call env.reset() first")
        action = tensordict.get(self.action_key)
        applied = self._fifo[..., 0, :].clone()
        self._fifo = torch.cat([self._fifo[..., 1:, :], action.unsqueeze(-2)], dim=-2)
        tensordict.set(self.action_key, applied)
        return tensordict

    def forward(self, tensordict):
        raise RuntimeError("ActionDelay is stateful and applies to env steps only, not to stored data")
