"""The moving-horizon estimator finds the state from the 4 sensors (and not without its fit), and
the output-feedback MPC runs in the evaluation harness with its estimate error reported."""
import json

import pytest
import torch

from ks_torchrl.agents.mhe import MovingHorizonEstimator
from ks_torchrl.envs import KuramotoSivashinskyEnv


def _chaotic_states(plant, n, seed):
    """States on the attractor: perturbed target states left 20 time units without control."""
    g = torch.Generator().manual_seed(seed)
    v = plant.target.expand(n, -1) + 0.5 * torch.randn(n, plant.grid_size, generator=g, dtype=plant.dtype)
    v = v - v.mean(-1, keepdim=True)
    return plant.rollout(v, torch.zeros(n, 80, plant.n_actuators, dtype=plant.dtype))[:, -1]


@pytest.mark.parametrize("fit", [True, False])
def test_mhe_finds_the_state_from_the_sensors(fit):
    plant = KuramotoSivashinskyEnv(target="E1").plant
    truth = _chaotic_states(plant, 4, seed=0)
    candidates = _chaotic_states(plant, 32, seed=1)
    far = plant.distance(truth[:, None] - candidates[None] + plant.target)[..., 0].min(1).values
    assert float(far.min()) > 0.3   # no candidate is the state: the fit has to find it
    mhe = MovingHorizonEstimator(plant, window=2.5, iters=20 if fit else 0, candidates=candidates if fit else None)
    g = torch.Generator().manual_seed(2)
    v, est = truth, mhe.update(plant.observe(truth))
    for _ in range(30):   # 7.5 time units of random actuation
        a = 0.3 * torch.randn(4, plant.n_actuators, generator=g, dtype=plant.dtype)
        v = plant.step(v, a)
        est = mhe.update(plant.observe(v), a)
    error = (est - v).pow(2).mean(-1).sqrt()
    if fit:
        assert float(error.median()) < 0.05, error   # measured: 0.005-0.026 (median 0.013)
    else:
        assert float(error.median()) > 0.3, error    # measured: 1.2-1.5 (the target rolled forward)


def test_mhe_bad_settings_are_named():
    plant = KuramotoSivashinskyEnv(target="E2").plant
    with pytest.raises(ValueError, match="window=0 must be positive"):
        MovingHorizonEstimator(plant, window=0)
    with pytest.raises(ValueError, match="window=inf must be positive and finite"):
        MovingHorizonEstimator(plant, window=float("inf"))
    with pytest.raises(ValueError, match="iters=-1"):
        MovingHorizonEstimator(plant, iters=-1)


def test_output_feedback_mpc_command(capsys):
    from ks_torchrl.cli import main

    assert main(["mpc", "target=E2", "n=2", "horizon=1", "iters=1", "first_iters=2", "t_end=1", "estimator=mhe",
                 "window=0.5", "mhe_iters=2", "candidates=4", "env.compile_gradient=false", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["controller"] == "output_feedback_mpc" and r["estimator"]["window"] == 0.5
    assert len(r["estimate_error"]) == 2 and len(r["estimate_error"][0]) == 4   # per start, per control step
    assert all(e >= 0 for row in r["estimate_error"] for e in row)
    assert main(["mpc", "target=E2", "estimator=kalman"]) == 2
    assert "estimator='kalman' is not valid" in capsys.readouterr().err
    assert main(["mpc", "target=E2", "estimator=mhe", "env.observation_delay=1"]) == 2
    assert "models neither sensor noise nor delay" in capsys.readouterr().err
    assert main(["mpc", "target=E2", "window=3"]) == 2
    assert "need estimator=mhe" in capsys.readouterr().err
