"""Rewards ``reward(state, action, distance) -> (*batch, 1)`` of the env, on the distance of
:mod:`~ks_torchrl.plant.objectives`."""
from __future__ import annotations

from .objectives import REWARD_EPS, log_distance


class NegativeDistance:
    """Reward ``-scale * d`` with ``d`` the RMS distance to the target (default ``scale = 1``)."""

    def __init__(self, scale: float = 1.0):
        self.scale = float(scale)

    def __call__(self, state, action, distance):
        return -self.scale * distance


class NegativeSquaredDistance:
    """Reward ``-scale * d^2`` (a quadratic LQR-like cost; add :class:`WithActionCost` for the actuation)."""

    def __init__(self, scale: float = 1.0):
        self.scale = float(scale)

    def __call__(self, state, action, distance):
        return -self.scale * distance**2


class NegativeLogDistance:
    r"""Reward ``-scale * log(d + eps)``: steep near the target, so that precision pays.

    The slope :math:`1/(d + \epsilon)` is 10 times larger at :math:`d = 0.1` than at
    :math:`d = 1`, where :math:`-d` has the same slope everywhere.
    """

    def __init__(self, scale: float = 1.0, eps: float = REWARD_EPS):
        self.scale = float(scale)
        self.eps = float(eps)

    def __call__(self, state, action, distance):
        return -self.scale * log_distance(distance, self.eps)


class WithActionCost:
    """``base(state, action, distance) - cost * sum_i a_i^2``: actuation is not free (as in LQR)."""

    def __init__(self, base, cost: float):
        if not cost >= 0:
            raise ValueError(f"action cost must be >= 0, got {cost!r}")
        self.base = base
        self.cost = float(cost)

    def __call__(self, state, action, distance):
        r = self.base(state, action, distance)
        return r - self.cost * action.pow(2).sum(-1, keepdim=True).to(r.dtype)


class WithDistanceCost:
    r"""``base(state, action, distance) - weight * d``: a constant slope far from the target.

    :math:`-\log(d + \epsilon)` flattens far away (slope :math:`1/d`: 0.5 at the attractor's
    :math:`d \approx 2` from E3, against 10 at :math:`d = 0.1`); adding :math:`-w d` keeps a
    slope of at least :math:`w` everywhere.
    """

    def __init__(self, base, weight: float):
        if not weight >= 0:
            raise ValueError(f"distance weight must be >= 0, got {weight!r}")
        self.base = base
        self.weight = float(weight)

    def __call__(self, state, action, distance):
        return self.base(state, action, distance) - self.weight * distance


REWARDS = {"distance": NegativeDistance, "squared_distance": NegativeSquaredDistance,
           "log_distance": NegativeLogDistance}


def resolve_reward(reward):
    """A reward by name (a key of :data:`REWARDS`, built with its defaults) or the callable given;
    an unknown name is a ``ValueError`` listing the known ones."""
    if isinstance(reward, str):
        if reward not in REWARDS:
            raise ValueError(f"unknown reward {reward!r}; valid: {sorted(REWARDS)} or a callable")
        return REWARDS[reward]()
    return reward
