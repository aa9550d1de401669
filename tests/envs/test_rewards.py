import math

import pytest
import torch

from ks_torchrl.plant import NegativeDistance, NegativeLogDistance, NegativeSquaredDistance, WithActionCost, WithDistanceCost, rms_distance


def test_rms_distance_is_the_l2_norm_independent_of_n():
    for n in (64, 256):
        x = torch.arange(n, dtype=torch.float64) * 22 / n
        v = torch.sin(2 * math.pi * x / 22)
        assert float(rms_distance(v, torch.zeros(n))) == pytest.approx(2 ** -0.5, rel=1e-12)


def test_rewards_order_states_by_distance():
    d = torch.tensor([[0.05], [0.2], [1.0]])
    a = torch.zeros(3, 4)
    for reward in (NegativeDistance(), NegativeSquaredDistance(), NegativeLogDistance()):
        r = reward(None, a, d)
        assert r[0] > r[1] > r[2]
    assert torch.allclose(NegativeLogDistance(eps=0.01)(None, a, d), -torch.log(d + 0.01))


def test_action_cost_penalises_actuation():
    d = torch.tensor([[0.3], [0.3]])
    a = torch.tensor([[0.0] * 4, [0.5] * 4])
    r = WithActionCost(NegativeDistance(), 0.5)(None, a, d)
    assert float(r[0]) == pytest.approx(-0.3) and float(r[1]) == pytest.approx(-0.3 - 0.5 * 1.0)
    with pytest.raises(ValueError, match="cost"):
        WithActionCost(NegativeDistance(), -1.0)


def test_distance_cost_keeps_a_slope_far_from_the_target():
    d = torch.tensor([[1.5], [2.5]])
    log = NegativeLogDistance(eps=0.01)
    r = WithDistanceCost(log, 1.0)(None, None, d)
    slope_log = float(log(None, None, d)[0] - log(None, None, d)[1])
    assert float(r[0] - r[1]) == pytest.approx(slope_log + 1.0)   # one more unit of reward per unit of d
    with pytest.raises(ValueError, match="weight"):
        WithDistanceCost(log, -1.0)
