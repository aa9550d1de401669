"""Multi-process collection: workers step their own envs and follow the trainer's weights."""
import pytest
import torch

from ks_torchrl.agents.ddpg import make_actor_critic, make_collector, make_exploration
from ks_torchrl.envs import make_env
from ks_torchrl.agents.nstep import NStepReturns
from ks_torchrl.pipeline.config import RecipeError, load_config


def test_workers_collect_and_follow_weight_updates():
    cfg = load_config("smoke", ["collector.num_workers=2", "exploration.param_noise=false",
                                "exploration.ou_sigma=0.0"])
    env = make_env(cfg, batch=cfg.env.num_envs // 2)
    actor, _ = make_actor_critic(cfg, env)
    policy = make_exploration(cfg, actor, env)
    collector = make_collector(cfg, env, policy, total_frames=4 * cfg.collector.frames_per_batch)
    try:
        batches = iter(collector)
        first = next(batches)
        assert first.numel() == cfg.collector.frames_per_batch
        assert first["action"].abs().max() > 0
        # plants of different workers start from different states
        obs0 = first["observation"].reshape(2, -1, *first["observation"].shape[-first.ndim + 1:][-1:])
        assert not torch.equal(obs0[0], obs0[1])
        # time is the last batch dimension, as n-step returns need: 3 steps on is 3 frames on
        out = NStepReturns(0.99, 3)(first)
        assert out["steps_to_next_obs"].max() == 3
        torch.testing.assert_close(out["next", "observation"][..., 0, :], first["observation"][..., 3, :])
        with torch.no_grad():
            for p in actor.parameters():
                p.zero_()
        collector.update_policy_weights_()
        next(batches)                      # the batch in flight may use the old weights
        later = next(batches)
        assert later["action"].abs().max() == 0
    finally:
        collector.shutdown()


def test_recipe_checks_worker_settings():
    with pytest.raises(RecipeError, match="multiple of collector.num_workers=3"):
        load_config("smoke", ["collector.num_workers=3", "exploration.param_noise=false"])
    with pytest.raises(RecipeError, match="param_noise=false"):
        load_config("smoke", ["collector.num_workers=2"])
