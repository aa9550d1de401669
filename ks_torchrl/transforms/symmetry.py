"""Data augmentation by the plant's reflection symmetry, as a replay-buffer transform."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

from ..plant.symmetry import reflect, reflect_actions, reflect_readings


class ReflectionAugmentation(Transform):
    r"""Replace a random share ``p`` of each sampled batch by its mirror image :math:`v(x) \to -v(-x)`.

    The reflection maps a transition of the KS plant with the paper's actuators and sensors onto
    another transition of the same plant (:mod:`ks_torchrl.plant.symmetry`: actuators permuted
    with negated amplitudes, sensors permuted with negated readings, the targets E1, E2, E3 and
    so the rewards unchanged). Mirrored rows are therefore transitions the plant could have
    produced, and the critic and the actor learn from both halves of the state space at once.

    Meant for a replay buffer (``TensorDictReplayBuffer(..., transform=ReflectionAugmentation())``):
    ``forward`` runs on every sample, writes new tensors and never touches the storage; the
    sample's ``index`` is kept, so the priorities of a prioritized buffer update the stored row.
    Rows are chosen by the transform's own ``torch.Generator`` (``seed``). TorchRL has no
    symmetry transform; the maps themselves are the tested ones of :mod:`ks_torchrl.plant.symmetry`.

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict(observation=torch.tensor([[1., 2., 3., 4.]]), action=torch.tensor([[1., 2., 3., 4.]]),
        ...                 batch_size=[1])
        >>> ReflectionAugmentation(p=1.0, state_keys=())(td)["observation"]
        tensor([[-4., -3., -2., -1.]])
    """

    def __init__(self, p: float = 0.5, observation_keys=("observation", ("next", "observation")),
                 state_keys=("state", ("next", "state")), action_keys=("action",), seed: int | None = None):
        if not (isinstance(p, (int, float)) and 0 <= p <= 1):
            raise ValueError(f"p must be a probability in [0, 1], got {p!r}")
        self.maps = {**{k: reflect_readings for k in observation_keys}, **{k: reflect for k in state_keys},
                     **{k: reflect_actions for k in action_keys}}
        keys = list(self.maps)
        super().__init__(in_keys=keys, out_keys=keys)
        self.p = float(p)
        self.generator = torch.Generator()
        if seed is not None:
            self.generator.manual_seed(seed)
        else:
            self.generator.seed()   # a fresh seed, without touching torch's global generator

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.p == 0 or tensordict.batch_dims == 0:
            return tensordict
        mirror = torch.rand(tensordict.batch_size, generator=self.generator) < self.p
        out = tensordict.copy()   # new TensorDict, shared leaves: the sample (and storage) stay untouched
        for key, fn in self.maps.items():
            value = tensordict.get(key, None)
            if value is None:
                continue
            mask = mirror.to(value.device).reshape(*mirror.shape, *([1] * (value.ndim - mirror.ndim)))
            out.set(key, torch.where(mask, fn(value), value))
        return out

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.forward(tensordict)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict   # rows enter the buffer as collected
