r"""The reflection symmetry of the KS control problem, :math:`v(x) \to -v(-x)`.

If :math:`v(x, t)` solves :math:`v_t + v v_x = -v_{xx} - v_{xxxx} + g` then :math:`-v(-x, t)`
solves it with forcing :math:`-g(-x, t)`. With the paper's layout (actuators at
:math:`0, L/4, L/2, 3L/4`, sensors at :math:`L/8, 3L/8, 5L/8, 7L/8`) the reflection maps the
actuators onto themselves in the order ``ACTUATOR_PERMUTATION`` with negated amplitudes and the
sensors onto themselves in the order ``SENSOR_PERMUTATION`` with negated readings, and it
leaves the shipped equilibria E1, E2, E3 unchanged (all tested). A transition
:math:`(o, a, r, o')` therefore has a mirror :math:`(-o_P, -a_P, r, -o'_P)`, the basis for data
augmentation or an equivariant actor.

Examples:
    >>> import torch
    >>> v = torch.arange(8.0)
    >>> reflect(v)
    tensor([-0., -7., -6., -5., -4., -3., -2., -1.])
"""
from __future__ import annotations

import torch

#: Actuator ``i`` of the reflected plant is actuator ``ACTUATOR_PERMUTATION[i]`` of the original.
ACTUATOR_PERMUTATION = (0, 3, 2, 1)
#: Sensor ``i`` of the reflected plant is sensor ``SENSOR_PERMUTATION[i]`` of the original.
SENSOR_PERMUTATION = (3, 2, 1, 0)


def reflect(v: torch.Tensor) -> torch.Tensor:
    r"""Grid values of :math:`-v(-x)` along the last axis (the grid point :math:`x_j = jL/N` goes to :math:`x_{-j}`)."""
    n = v.shape[-1]
    return -v[..., (-torch.arange(n, device=v.device)) % n]


def reflect_actions(a: torch.Tensor) -> torch.Tensor:
    """Amplitudes of the paper's 4 actuators under the reflection."""
    return -a[..., list(ACTUATOR_PERMUTATION)]


def reflect_readings(o: torch.Tensor) -> torch.Tensor:
    """Readings of the paper's 4 sensors under the reflection (any frame history: the last axis
    holds consecutive groups of 4)."""
    groups = o.reshape(*o.shape[:-1], -1, len(SENSOR_PERMUTATION))
    return -groups[..., list(SENSOR_PERMUTATION)].reshape(o.shape)


__all__ = ["ACTUATOR_PERMUTATION", "SENSOR_PERMUTATION", "reflect", "reflect_actions", "reflect_readings"]
