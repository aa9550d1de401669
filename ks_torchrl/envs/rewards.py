"""Distances and rewards between a state and a target."""
from __future__ import annotations

import torch


def rms_distance(state: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    r"""RMS over the grid of :math:`v - v_{target}`: :math:`d = \|v - v_T\|_2 / \sqrt{N}`, shape ``(*batch, 1)``.

    This is the :math:`L^2` norm :math:`(\frac1L\int (v - v_T)^2 dx)^{1/2}` of the field, independent of N.
    """
    return (state - target).pow(2).mean(-1, keepdim=True).sqrt()


class NegativeDistance:
    """Reward ``-scale * d`` with ``d`` the RMS distance to the target (default ``scale = 1``)."""

    def __init__(self, scale: float = 1.0):
        self.scale = float(scale)

    def __call__(self, state, action, distance):
        return -self.scale * distance


class NegativeSquaredDistance:
    """Reward ``-scale * d^2 - action_cost * |a|^2 / n_actuators`` (a quadratic LQR-like cost)."""

    def __init__(self, scale: float = 1.0, action_cost: float = 0.0):
        self.scale = float(scale)
        self.action_cost = float(action_cost)

    def __call__(self, state, action, distance):
        cost = self.scale * distance**2
        if self.action_cost:
            cost = cost + self.action_cost * action.pow(2).mean(-1, keepdim=True).to(cost.dtype)
        return -cost


class NegativeLogDistance:
    r"""Reward ``-scale * log(d + eps)``: steep near the target, so that precision pays.

    The slope :math:`1/(d + \epsilon)` is 10 times larger at :math:`d = 0.1` than at
    :math:`d = 1`, where :math:`-d` has the same slope everywhere.
    """

    def __init__(self, scale: float = 1.0, eps: float = 0.01):
        self.scale = float(scale)
        self.eps = float(eps)

    def __call__(self, state, action, distance):
        return -self.scale * torch.log(distance + self.eps)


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
