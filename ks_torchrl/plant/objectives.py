r"""Distance to the target and the objectives built on it, each defined once.

* :func:`rms_distance`: :math:`d = \|v - v_T\|_2/\sqrt N`, the figure of merit of every controller
  (the env's ``"distance"``, the success test of the evaluation, the rewards and objectives).
* :func:`log_distance`: :math:`\log(d + \epsilon)`; the rewards use :math:`\epsilon = 0.01`
  (:data:`REWARD_EPS`), the model-based objectives :math:`\epsilon = 10^{-3}` (:data:`OBJECTIVE_EPS`).
* :func:`soft_time`: the minimum-time surrogate of the model-based stages.
* :func:`first_hit_times`: the first time a distance falls below a threshold.
"""
from __future__ import annotations

import math

import torch

#: :math:`\epsilon` of :func:`log_distance` in the ``log_distance`` reward.
REWARD_EPS = 0.01
#: :math:`\epsilon` of :func:`log_distance` in the model-based objectives (APG, optimiser, MPC).
OBJECTIVE_EPS = 1e-3


def rms_distance(state: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    r"""RMS over the grid of :math:`v - v_{target}`: :math:`d = \|v - v_T\|_2 / \sqrt{N}`, shape ``(*batch, 1)``.

    This is the :math:`L^2` norm :math:`(\frac1L\int (v - v_T)^2 dx)^{1/2}` of the field, independent of N.
    In a box (``target`` of shape ``(N_y, N_x)``) the mean is over both axes.
    """
    diff = (state - target).pow(2)
    if target.dim() > 1:
        diff = diff.flatten(-target.dim())
    return diff.mean(-1, keepdim=True).sqrt()


def log_distance(d: torch.Tensor, eps: float = OBJECTIVE_EPS) -> torch.Tensor:
    r""":math:`\log(d + \epsilon)`, elementwise."""
    return torch.log(d + eps)


def soft_time(d: torch.Tensor, success_distance: float = 0.1, tau: float = 0.25) -> torch.Tensor:
    r"""The minimum-time surrogate: the mean of :math:`\sigma((\log d - \log d_s)/\tau)` over the
    distances ``d`` (a smooth count of the control steps spent above the success distance
    :math:`d_s`) plus a tenth of the mean :func:`log_distance`, for a gradient far from the target."""
    return (torch.sigmoid((torch.log(d) - math.log(success_distance)) / tau).mean()
            + 0.1 * log_distance(d).mean())


#: Objectives of the model-based stages by name: ``(distances, success_distance, tau) -> scalar``.
OBJECTIVES = {
    "log_distance": lambda d, success_distance, tau: log_distance(d).mean(),
    "soft_time": soft_time,
}


def objective(name: str, d: torch.Tensor, success_distance: float = 0.1, tau: float = 0.25) -> torch.Tensor:
    """The objective ``name`` (a key of :data:`OBJECTIVES`) of distances ``d``."""
    if name not in OBJECTIVES:
        raise ValueError(f"unknown objective {name!r}; valid: {', '.join(OBJECTIVES)}")
    return OBJECTIVES[name](d, success_distance, tau)


def first_hit_times(distance: torch.Tensor, dt: float, threshold: float) -> list:
    """Per row of ``distance`` (value after control step 1, 2, ...), the first time below ``threshold``."""
    out = []
    for row in distance < threshold:
        idx = torch.nonzero(row).reshape(-1)
        out.append(float((int(idx[0]) + 1) * dt) if idx.numel() else None)
    return out


__all__ = ["OBJECTIVES", "OBJECTIVE_EPS", "REWARD_EPS", "first_hit_times", "log_distance", "objective",
           "rms_distance", "soft_time"]
