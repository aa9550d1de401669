"""The readout of what a window of readings knows of the state (analysis/readout.py, ``ks-torchrl readout``)."""
import json
import sys

import pytest
import torch

import forkserver

from ks_torchrl.analysis.readout import apply_readout, error_at, fit_readout, readout, rms, windows


def test_a_ridge_readout_recovers_a_linear_map_and_the_window_holds_the_past_readings():
    g = torch.Generator().manual_seed(0)
    z = torch.randn(500, 6, generator=g, dtype=torch.float64)
    w = torch.randn(6, 3, generator=g, dtype=torch.float64)
    y = z @ w + 0.5
    weights = fit_readout(z, y, ridge=1e-12)
    torch.testing.assert_close(apply_readout(weights, z), y, rtol=0, atol=1e-8)
    readings = torch.randn(2, 5, 4, generator=g, dtype=torch.float64)
    win = windows(readings, 3)
    assert win.shape == (2, 5, 12)
    torch.testing.assert_close(win[:, 4], readings[:, 2:5].reshape(2, 12))   # oldest first
    torch.testing.assert_close(win[:, 0], readings[:, 0].repeat(1, 3))       # padded by the first reading
    with pytest.raises(ValueError, match="frames=0"):
        windows(readings, 0)


def test_a_longer_window_knows_no_less_of_the_state_on_the_loops_it_was_fitted_on():
    from ks_torchrl.envs.make import VALIDATION_BANK_SEED
    from ks_torchrl.analysis.readout import closed_loops
    from ks_torchrl.pipeline.evaluate import load_policy
    cfg, actor, _ = load_policy("E2")
    loops = closed_loops(cfg, actor, 8, 5.0, VALIDATION_BANK_SEED)
    errors = []
    for k in (1, 4, 16):   # nested features: the in-sample error cannot grow
        weights = fit_readout(windows(loops["readings"], k), loops["state"], ridge=1e-10)
        errors.append(float(rms(apply_readout(weights, windows(loops["readings"], k)), loops["state"]).mean()))
    assert errors[0] > errors[1] > errors[2] > 0, errors
    at = error_at(torch.arange(10.0).reshape(1, 10).expand(3, -1), dt=0.5, times=(1.0, 100.0))
    assert at["t1"]["median"] == 2.0 and at["t100"]["median"] == 9.0


def test_the_command_reports_each_window_and_refuses_bad_input(tmp_path):
    cli = [sys.executable, "-m", "ks_torchrl.cli", "readout", "policy=E2_sensors"]
    proc = forkserver.run(cli + ["frames=2,8", "fit_n=16", "n=8", "mhe_n=0", "--json"], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout)
    assert set(result["window"]) == {"2", "8"} and result["target"] == "E2" and "mhe" not in result
    assert all(0 < v["t5"]["median"] < result["baseline_rms"] for v in result["window"].values())
    bad = forkserver.run(cli + ["frames=8", "n=8", "mhe_n=9"], capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "mhe_n=9 must be in [0, n=8]" in bad.stderr
    with pytest.raises(ValueError, match="frames="):
        readout("E2", frames=(0,))


def test_a_memory_policy_is_read_from_its_memory_too(tmp_path):
    from ks_torchrl.agents.ddpg import make_actor_critic
    from ks_torchrl.envs import make_env
    from ks_torchrl.pipeline.checkpoint import save_policy_file
    from ks_torchrl.pipeline.config import load_config
    torch.manual_seed(0)
    cfg = load_config("E2_sensors", ["network.memory=gru", "network.memory_size=8", "env.frame_stack=1", "logger.backend=none"])
    actor, critic = make_actor_critic(cfg, make_env(cfg, batch=1))
    save_policy_file(tmp_path / "memory.pt", cfg, actor, critic, "test", 0, 0)
    out = readout(str(tmp_path / "memory.pt"), frames=(1,), fit_n=8, n=4, t_end=3.0, mhe_n=0, times=(2.5,), log=lambda *a: None)
    assert out["memory"]["size"] == 8 and 0 < out["memory"]["t2.5"]["median"] < float("inf")
