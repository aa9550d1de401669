"""DDPGLoss + SoftUpdate learn a problem whose optimal action is visible only through the
bootstrapped value: x' = x + a, reward -|x|^2 of the *current* state. A broken target update
(tau = 0: targets stay at their random initialisation) or a broken loss must fail it."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from ks_torchrl.agents.networks import make_actor, make_critic


def transitions(n, gen):
    x = 2 * torch.rand(n, 2, generator=gen) - 1
    a = torch.rand(n, 2, generator=gen) - 0.5
    nxt = x + a
    return TensorDict({"observation": x, "action": a,
                       "next": {"observation": nxt, "reward": -(x ** 2).sum(-1, keepdim=True),
                                "done": torch.zeros(n, 1, dtype=torch.bool),
                                "terminated": torch.zeros(n, 1, dtype=torch.bool)}}, [n])


def train(tau=0.02, flip_sign=False, updates=500):
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    actor = make_actor(2, 2, [32, 32], ["swish", "tanh"], bound=0.5)
    critic = make_critic(2, 2, [64, 64], ["swish", "swish"])
    loss = DDPGLoss(actor, critic, delay_actor=True, delay_value=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    target = SoftUpdate(loss, tau=tau)
    opt = torch.optim.Adam(loss.parameters(), lr=2e-3)
    data = transitions(20000, gen)
    for _ in range(updates):
        batch = data[torch.randint(0, 20000, (128,), generator=gen)]
        out = loss(batch)
        total = out["loss_value"] + (-1 if flip_sign else 1) * out["loss_actor"]
        opt.zero_grad()
        total.backward()
        opt.step()
        target.step()
    x = 2 * torch.rand(500, 2, generator=gen) - 1
    with torch.no_grad():
        a = actor(TensorDict({"observation": x}, [500]))["action"]
    return torch.nn.functional.cosine_similarity(a, -x, dim=-1).mean().item()


def test_ddpg_learns_to_steer_to_origin():
    assert train() > 0.9


@pytest.mark.parametrize("broken", [dict(tau=0.0), dict(flip_sign=True)])
def test_broken_target_update_or_loss_fails(broken):
    assert train(**broken) < 0.5
