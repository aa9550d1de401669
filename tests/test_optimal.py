"""Open-loop optimal control through the solver: it must do what zero actuation cannot."""
import json

import pytest

from ks_torchrl.cli import main
from ks_torchrl.config import load_config
from ks_torchrl.envs import PerturbedState, get_system
from ks_torchrl.optimal import open_loop_optimal


def test_optimised_actuation_returns_to_E2_where_none_leaves():
    cfg = load_config("E2")
    near = PerturbedState(get_system("ks").target_state("E2"), amplitude=0.3, max_mode=8)
    free = open_loop_optimal(cfg, n=3, horizon=10.0, iters=1, lr=0.0, initial=near)   # a = 0 throughout
    assert free["reached"] == 0   # never below 0.1 without actuation
    opt = open_loop_optimal(cfg, n=3, horizon=10.0, iters=60, initial=near)
    # measured: 2 of the 3 below 0.1 within 5.5 time units, the third at 0.12 after 10 (60 iterations)
    assert opt["reached"] >= 2 and max(opt["final_distance"]) < 0.15
    assert sum(opt["final_distance"]) < 0.3 * sum(free["final_distance"])
    assert opt["objective"][-1] < opt["objective"][0] - 1.0


def test_cli_reports_json(capsys):
    assert main(["optimal", "target=E3", "n=2", "horizon=1", "iters=2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["target"] == "E3" and out["n"] == 2 and len(out["objective"]) == 2
    assert main(["optimal", "target=E9", "n=1"]) == 2
    assert main(["optimal", "target=E2", "env.nonsense=1"]) == 2   # recipe overrides are checked
    assert main(["optimal", "target=E2", "iters=0"]) == 2
    assert "iters=0" in capsys.readouterr().err


@pytest.mark.parametrize("bad", [{"iters": 0}, {"n": 0}, {"horizon": -1.0}])
def test_bad_arguments_are_named(bad):
    key = next(iter(bad))
    with pytest.raises(ValueError, match=f"{key}="):
        open_loop_optimal(load_config("E2"), **bad)
