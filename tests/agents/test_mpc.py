"""The receding-horizon controller: it steers through the plant's gradients, in the evaluation harness."""
import json

import pytest
import torch

from ks_torchrl.agents.mpc import MPC
from ks_torchrl.analysis.optimal import best_reference
from ks_torchrl.envs import PerturbedState, get_system, make_env
from ks_torchrl.pipeline.config import load_config
from ks_torchrl.pipeline.evaluate import run_policy

NEAR = PerturbedState(get_system("ks").target_state("E2"), amplitude=0.5, max_mode=8)


def _final_distance(policy, cfg):
    return run_policy(cfg, policy, 4, 6.0, initial=NEAR)["distance"][:, -1]


@pytest.mark.parametrize("broken", [False, True])
def test_mpc_steers_to_the_target_only_with_the_gradient_through_the_loop(broken, monkeypatch):
    cfg = load_config("E2_sensors", ["env.compile_gradient=false"])   # eager: the compilation is tested in solver/
    plant = make_env(cfg, batch=1, train=False).base_env.plant
    if broken:   # the prediction's distances carry no gradient to the plan: Adam cannot move it
        from ks_torchrl.agents import mpc as mpc_module
        real = mpc_module.closed_loop

        def cut(*args, **kwargs):
            traj = real(*args, **kwargs)
            traj.distances = traj.distances.detach().requires_grad_(True)
            return traj
        monkeypatch.setattr(mpc_module, "closed_loop", cut)
    controller = MPC(plant, horizon=3.0, iters=3, first_iters=30)
    with torch.no_grad():
        zero = _final_distance(lambda td: td.set("action", torch.zeros(*td.batch_size, 4)), cfg)
    controlled = _final_distance(controller, cfg)
    assert controller.stats["steps"] == 24 and controller.stats["iterations"] == (0 if broken else 30 + 23 * 3)
    if broken:   # no plan moves: the actions stay zero
        torch.testing.assert_close(controlled, zero)
    else:        # measured: mean final distance 0.17 against 0.91 without control
        assert float(controlled.mean()) < 0.3 * float(zero.mean()), (controlled, zero)


def test_mpc_bad_settings_are_named():
    plant = make_env(load_config("E2_sensors"), batch=1, train=False).base_env.plant
    with pytest.raises(ValueError, match="horizon=0"):
        MPC(plant, horizon=0)
    with pytest.raises(ValueError, match="unknown objective 'fast'"):
        MPC(plant, objective="fast")


def test_best_reference_takes_the_earliest_time_per_start():
    a = {"target": "E1", "time_to_target": [5.0, None, 30.0, None]}
    b = {"target": "E1", "first_hit_times": [6.0, 12.0, 18.0, None], "time_to_target": [None] * 4}
    r = best_reference({"a": a, "b": b})
    assert r["time_to_target"] == [5.0, 12.0, 18.0, None] and r["source"] == ["a", "b", "b", None]
    assert r["within"] == 3 and r["reached"] == 3 and r["references"]["a"]["within"] == 1
    # a reference on fewer starts covers the first of them (the evaluation bank's order)
    short = best_reference({"a": a, "c": {"target": "E1", "time_to_target": [1.0, None]}})
    assert short["time_to_target"] == [1.0, None, 30.0, None] and short["source"] == ["c", None, "a", None]
    assert short["references"]["c"]["n"] == 2 and short["references"]["c"]["best_of"] == 1
    with pytest.raises(ValueError, match="different targets"):
        best_reference({"a": a, "c": {"target": "E2", "time_to_target": [1.0] * 4}})


def test_mpc_and_reference_commands(tmp_path, capsys):
    from ks_torchrl.cli import main

    # eager: the compilation is tested in solver/
    assert main(["mpc", "target=E2", "n=2", "horizon=1", "iters=1", "first_iters=2", "t_end=1",
                 "env.compile_gradient=false", "--json"]) == 0
    mpc = json.loads(capsys.readouterr().out)
    assert mpc["n"] == 2 and len(mpc["first_hit_times"]) == 2 and mpc["seconds_per_control_step"] > 0
    (tmp_path / "mpc.json").write_text(json.dumps(mpc))
    (tmp_path / "other.json").write_text(json.dumps({"target": "E2", "time_to_target": [0.5, None]}))
    assert main(["reference", f"inputs={tmp_path / 'mpc.json'},{tmp_path / 'other.json'}", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["time_to_target"][0] <= 0.5
    assert main(["mpc", "target=E2", "n=0"]) == 2
    assert "n and t_end must be positive" in capsys.readouterr().err
    assert main(["reference", f"inputs={tmp_path / 'missing.json'}"]) == 2
    assert "not a readable JSON reference" in capsys.readouterr().err


def test_a_blown_up_row_does_not_freeze_the_other_plans(monkeypatch):
    """Rows are independent: a start whose prediction is non-finite keeps its plan while the
    others are optimised (before, one such row skipped every iteration for the whole batch)."""
    from ks_torchrl.agents import mpc as mpc_module
    real = mpc_module.closed_loop

    def first_row_blows_up(*args, **kwargs):
        traj = real(*args, **kwargs)
        traj.distances = torch.cat([traj.distances[:1] * float("nan"), traj.distances[1:]])
        return traj
    monkeypatch.setattr(mpc_module, "closed_loop", first_row_blows_up)
    plant = make_env(load_config("E2_sensors", ["env.compile_gradient=false"]), batch=1, train=False).base_env.plant
    controller = MPC(plant, horizon=1.0, iters=2, first_iters=4)
    starts = NEAR.sample(3, torch.Generator().manual_seed(0)).to(plant.dtype)
    controller.act(starts)
    assert controller.stats["skipped"] == 0 and controller.stats["iterations"] == 4
    assert controller.plan[0].abs().max() == 0 and controller.plan[1:].abs().min(-1).values.max() > 0
