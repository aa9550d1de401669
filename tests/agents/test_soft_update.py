"""ForeachSoftUpdate moves the target parameters exactly as TorchRL's SoftUpdate does."""
import copy

import torch
from torchrl.objectives import DDPGLoss, SoftUpdate

from ks_torchrl.agents.losses import ForeachSoftUpdate
from ks_torchrl.agents.networks import make_actor, make_critic


def _loss(seed):
    torch.manual_seed(seed)
    return DDPGLoss(make_actor(4, 4, hidden=(8, 8)), make_critic(4, 4, hidden=(8, 8)),
                    delay_actor=True, delay_value=True)


def test_foreach_soft_update_matches_torchrl():
    ours, ref = _loss(0), _loss(0)
    up_ours, up_ref = ForeachSoftUpdate(ours, tau=0.1), SoftUpdate(ref, tau=0.1)
    before = copy.deepcopy(ours.target_value_network_params.flatten_keys().to_dict())
    for loss in (ours, ref):   # move the online parameters away from the targets
        with torch.no_grad():
            for p in loss.parameters():
                p.add_(1.0)
    for _ in range(3):
        up_ours.step()
        up_ref.step()
    for name in ("target_actor_network_params", "target_value_network_params"):
        a = getattr(ours, name).flatten_keys()
        b = getattr(ref, name).flatten_keys()
        for key in b.keys():
            torch.testing.assert_close(a[key], b[key], rtol=0, atol=1e-7)
    after = ours.target_value_network_params.flatten_keys()
    assert any(not torch.equal(after[k], before[k]) for k in before)   # the targets did move
    assert not any(p.requires_grad for p in after.values())
