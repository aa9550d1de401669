"""Collection on TorchRL's Ray backend, against a local Ray instance started here (one worker: two
would need a third process on a 2-core machine, and the weight-sync rendezvous has a fixed 60 s timeout):
the workers follow weight updates, and the SIGKILL of the worker's process ends the collection in
one line (the run's watchdog), with no process of the cluster left once the run has shut it down."""
import os
import signal
import time

import pytest
import torch

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.timeout(150)   # whole runs in processes of their own

from ks_torchrl.agents.ddpg import make_actor_critic, make_collector, make_exploration  # noqa: E402
from ks_torchrl.envs import make_env
from ks_torchrl.pipeline.config import load_config  # noqa: E402


def test_ray_workers_collect_follow_weight_updates_and_a_killed_one_ends_the_collection(monkeypatch, survivors):
    from ks_torchrl.pipeline.faults import WorkerLost
    from ks_torchrl.pipeline.watchdog import CollectorWatchdog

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

        dog = CollectorWatchdog(collector, "ray", stall_floor_s=60)
        assert len(dog._pids) == 1   # the actor's process, found on this node
        (name, pid), = dog._pids.items()
        assert any(p == pid and cmd.startswith("ray::") for p, _, cmd in survivors())
        # at the learner's priority, not Ray's default nice 15 (behind every other process)
        assert os.getpriority(os.PRIO_PROCESS, pid) == os.getpriority(os.PRIO_PROCESS, 0)
        os.kill(pid, signal.SIGKILL)
        t0 = time.monotonic()
        with pytest.raises(WorkerLost, match=f"ray collector actor 0 \\(process {pid}\\) died"):
            for _ in dog.batches(batches):
                pass
        assert time.monotonic() - t0 < 30
        dog.close()
    finally:
        collector.shutdown()
        ray.shutdown()
    deadline = time.monotonic() + 20
    while survivors() and time.monotonic() < deadline:
        time.sleep(0.5)
    assert not survivors()   # the cluster this test started is gone with it
