"""Collection on TorchRL's Ray backend, against a local Ray instance started here (one worker: two
would need a third process on a 2-core machine, and the weight-sync rendezvous has a fixed 60 s timeout)."""
import pytest
import torch

ray = pytest.importorskip("ray")

from ks_torchrl.agents.ddpg import make_actor_critic, make_collector, make_exploration  # noqa: E402
from ks_torchrl.envs import make_env
from ks_torchrl.pipeline.config import load_config  # noqa: E402


def test_ray_workers_collect_and_follow_weight_updates(monkeypatch):
    from datetime import timedelta

    # TorchRL waits 60 s for the workers' weight-sync rendezvous; a loaded 2-core machine can
    # take longer to start them, so the trainer side waits up to 5 minutes here
    monkeypatch.setattr("torchrl.weight_update._ray._DIST_TIMEOUT", timedelta(seconds=300))
    cfg = load_config("smoke", [
        "collector.num_workers=1", "collector.backend=ray", "exploration.param_noise=false", "exploration.ou_sigma=0.0",
        "collector.ray_init={num_cpus: 2, include_dashboard: false, log_to_driver: false}",
        "collector.ray_cpus_per_worker=0.5"])
    env = make_env(cfg, batch=cfg.env.num_envs)
    actor, _ = make_actor_critic(cfg, env)
    policy = make_exploration(cfg, actor, env)
    collector = make_collector(cfg, env, policy, total_frames=10 * cfg.collector.frames_per_batch)
    try:
        collector.update_policy_weights_(policy)
        batches = iter(collector)
        first = next(batches)
        assert first.numel() == cfg.collector.frames_per_batch and first["action"].abs().max() > 0
        assert torch.isfinite(first["next", "distance"]).all()
        with torch.no_grad():
            for p in actor.parameters():
                p.zero_()
        collector.update_policy_weights_(policy)
        next(batches)
        assert next(batches)["action"].abs().max() == 0
    finally:
        collector.shutdown()
        ray.shutdown()
