"""n-step returns: the stored targets against a hand computation, and what the loss bootstraps with."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.modules import ValueOperator
from torchrl.objectives import DDPGLoss, ValueEstimators

from ks_torchrl.agents.ddpg import make_actor_critic
from ks_torchrl.envs import make_env
from ks_torchrl.agents.nstep import NStepReturns
from ks_torchrl.pipeline.config import RecipeError, load_config
from ks_torchrl.pipeline.stages import DDPGStage


def _batch(T=8, terminated_at=None, plants=2):
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(plants, T + 1, 3, generator=g)
    term = torch.zeros(plants, T, 1, dtype=torch.bool)
    if terminated_at is not None:
        term[:, terminated_at] = True
    return TensorDict({"observation": obs[:, :-1], "action": torch.randn(plants, T, 2, generator=g),
                       "next": {"observation": obs[:, 1:], "reward": torch.randn(plants, T, 1, generator=g),
                                "done": term.clone(), "terminated": term.clone()}}, [plants, T])


def test_returns_match_a_hand_computation():
    gamma, n, T = 0.9, 3, 8
    td = _batch(T)
    out = NStepReturns(gamma, n)(td)
    r = td["next", "reward"][..., 0]
    for t in range(T):
        k = min(n, T - t)
        expected = sum(gamma**i * r[:, t + i] for i in range(k))
        torch.testing.assert_close(out["next", "reward"][:, t, 0], expected)
        assert (out["steps_to_next_obs"][:, t] == k).all()
        torch.testing.assert_close(out["next", "observation"][:, t], td["next", "observation"][:, t + k - 1])
    torch.testing.assert_close(out["observation"], td["observation"])   # the stored state is unchanged


def test_window_stops_at_a_termination_and_carries_its_flag():
    td = _batch(10, terminated_at=4)
    out = NStepReturns(0.9, 3)(td)
    # windows that reach the terminal step 4 end there and say so: no bootstrap beyond a divergence
    assert out["steps_to_next_obs"][0, :5].tolist() == [3, 3, 3, 2, 1]
    assert out["next", "terminated"][0, :, 0].tolist() == [False, False, True, True, True] + [False] * 5
    torch.testing.assert_close(out["next", "observation"][:, 2], td["next", "observation"][:, 4])
    r = td["next", "reward"][0, :, 0]
    torch.testing.assert_close(out["next", "reward"][0, 2, 0], r[2] + 0.9 * r[3] + 0.81 * r[4])
    # the next episode's steps are not summed into the terminal one's
    torch.testing.assert_close(out["next", "reward"][0, 4, 0], r[4])


def test_td0_estimator_bootstraps_with_gamma_to_the_n():
    """TorchRL's TD(0) estimator reads steps_to_next_obs: target = R_n + gamma^n Q'(o_{t+n})."""
    actor = ValueOperator(torch.nn.Linear(3, 2), in_keys=["observation"], out_keys=["action"])

    class Q(torch.nn.Module):
        def forward(self, obs, act):
            return obs.sum(-1, keepdim=True) + 0 * act.sum(-1, keepdim=True)

    critic = ValueOperator(Q(), in_keys=["observation", "action"], out_keys=["state_action_value"])
    loss = DDPGLoss(actor, critic, delay_actor=True, delay_value=True)
    gamma, n = 0.9, 3
    loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
    out = NStepReturns(gamma, n)(_batch(8)).reshape(-1)
    target = loss.value_estimator.value_estimate(out.clone())
    expected = out["next", "reward"] + gamma ** out["steps_to_next_obs"].unsqueeze(-1) * \
        out["next", "observation"].sum(-1, keepdim=True)
    torch.testing.assert_close(target, expected)


def test_trainer_stores_n_step_targets(tmp_path):
    cfg = load_config("smoke", [f"run_dir={tmp_path}", "loss.n_steps=4", "collector.total_frames=160"])
    trainer = DDPGStage(cfg, tmp_path / "run", log=lambda *a: None)
    trainer.train()
    stored = trainer.buffer[:]
    steps = stored["steps_to_next_obs"]
    assert steps.max() == 4 and steps.min() >= 1
    # a row holds what the loss and its n-step estimator read, and nothing else
    assert set(stored.keys(True, True)) - {"index"} == set(trainer.stored_keys)
    assert {"steps_to_next_obs", ("next", "reward"), ("next", "state"), "state"} <= set(trainer.stored_keys)


def test_n_steps_below_one_is_refused():
    with pytest.raises(RecipeError, match="loss.n_steps=0"):
        load_config("smoke", ["loss.n_steps=0"])
