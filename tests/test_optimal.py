"""Open-loop optimal control through the solver: it must do what zero actuation cannot."""
import json

import pytest

from ks_torchrl.cli import main
from ks_torchrl.pipeline.config import load_config
from ks_torchrl.envs import PerturbedState, get_system
from ks_torchrl.analysis.optimal import open_loop_optimal


def test_optimised_actuation_returns_to_E2_where_none_leaves():
    cfg = load_config("E2_sensors", ["env.compile_gradient=false"])   # eager: the compilation is tested in solver/
    near = PerturbedState(get_system("ks").target_state("E2"), amplitude=0.3, max_mode=8)
    free = open_loop_optimal(cfg, n=3, horizon=10.0, iters=1, lr=0.0, initial=near)   # a = 0 throughout
    assert free["reached"] == 0   # never below 0.1 without actuation
    opt = open_loop_optimal(cfg, n=3, horizon=10.0, iters=60, initial=near)
    # measured: 2 of the 3 below 0.1 within 5.5 time units, the third at 0.12 after 10 (60 iterations)
    assert opt["reached"] >= 2 and max(opt["final_distance"]) < 0.15
    assert sum(opt["final_distance"]) < 0.3 * sum(free["final_distance"])
    assert opt["objective"][-1] < opt["objective"][0] - 1.0


def test_cli_reports_json(capsys):
    # eager: the compilation is tested in solver/
    assert main(["optimal", "target=E3", "n=2", "horizon=1", "iters=2", "env.compile_gradient=false", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["target"] == "E3" and out["n"] == 2 and len(out["objective"]) == 2
    assert out["command"] == "ks-torchrl optimal target=E3 n=2 horizon=1 iters=2 env.compile_gradient=false --json"
    assert out["commit"]
    assert main(["optimal", "target=E9", "n=1"]) == 2
    assert main(["optimal", "target=E2", "env.nonsense=1"]) == 2   # recipe overrides are checked
    assert main(["optimal", "target=E2", "iters=0"]) == 2
    assert "iters=0" in capsys.readouterr().err
    assert main(["optimal", "target=E2", "n=0"]) == 2   # not silently the default
    assert "n=0" in capsys.readouterr().err


@pytest.mark.parametrize("bad", [{"iters": 0}, {"n": 0}, {"horizon": -1.0}])
def test_bad_arguments_are_named(bad):
    key = next(iter(bad))
    with pytest.raises(ValueError, match=f"{key}="):
        open_loop_optimal(load_config("E2_sensors"), **bad)


@pytest.mark.timeout(150)   # four closed loops and 16 optimiser iterations over 25 time units
def test_warm_start_from_a_policy_is_never_worse_than_the_policy():
    from ks_torchrl.pipeline.evaluate import load_policy
    from ks_torchrl.analysis.optimal import closed_loop_actions, per_start_ratios

    pcfg, actor, _ = load_policy("E2")
    pcfg.env.compile_gradient = False   # eager: the compilation is tested in solver/
    own = closed_loop_actions(pcfg, actor, n=4, horizon=25.0)
    assert own["action"].shape == (4, 100, 4) and any(t is not None for t in own["time_to_target"])
    # zero iterations of learning: the first iterate replays the policy's actions exactly
    replay = open_loop_optimal(pcfg, n=4, horizon=25.0, iters=1, lr=0.0, warm_start=own["action"])
    assert replay["time_to_target"] == own["time_to_target"]
    better = open_loop_optimal(pcfg, n=4, horizon=25.0, iters=15, warm_start=own["action"], objective="soft_time")
    for mine, ref in zip(own["time_to_target"], better["time_to_target"]):
        assert mine is None or (ref is not None and ref <= mine)
    r = per_start_ratios(own["time_to_target"], better["time_to_target"])
    assert r["both_reached"] >= 1 and r["ratio_median"] >= 1.0


def test_per_start_ratios_by_hand():
    from ks_torchrl.analysis.optimal import per_start_ratios

    r = per_start_ratios([10.0, 30.0, None, 8.0], [5.0, 20.0, 4.0, 16.0])
    assert r == {"both_reached": 3, "ratio_median": 1.5, "ratio_p90": 2.0, "faster": 1}


def test_bad_warm_start_and_objective_are_named():
    cfg = load_config("E2_sensors")
    with pytest.raises(ValueError, match="unknown objective 'fastest'"):
        open_loop_optimal(cfg, n=2, objective="fastest")
    with pytest.raises(ValueError, match=r"warm_start must have shape \(2, K, 4\)"):
        open_loop_optimal(cfg, n=2, warm_start=[[0.0]])
    assert main(["optimal", "target=E2", "n=2", "iters=1", "warm_start=E2", "env.actuator_normalisation=peak"]) == 2
