"""Feedback laws as references (`ks-torchrl feedback`): the local proportional controller, LQR and
LQG at the recipe's size, tuned on the validation bank and scored on the evaluation starts."""
import json

import pytest
import torch

from ks_torchrl.agents.linear import ProportionalPolicy
from ks_torchrl.analysis.experiments import feedback_reference, make_controller
from ks_torchrl.cli import main
from ks_torchrl.pipeline.config import load_config
from tensordict import TensorDict


def test_proportional_law_is_minus_gain_times_each_sensors_deviation_clipped():
    target = torch.tensor([0.5, -0.5, 0.0])
    policy = ProportionalPolicy(target, gain=2.0, action_bound=1.0)
    y = torch.tensor([[0.5, -0.5, 0.0, 0.7, -0.2, 0.1]])   # two frames: only the newest three count
    action = policy(TensorDict({"observation": y}, batch_size=[1]))["action"]
    assert torch.allclose(action, torch.tensor([[-0.4, -0.6, -0.2]]))
    far = policy(TensorDict({"observation": torch.tensor([[3.0, 3.0, -3.0]])}, batch_size=[1]))["action"]
    assert far.tolist() == [[-1.0, -1.0, 1.0]]
    with pytest.raises(ValueError, match="4 actuators, 3 sensors"):
        ProportionalPolicy(target, gain=1.0, action_bound=1.0, n_actuators=4)
    with pytest.raises(ValueError, match="gain must be a number >= 0, got -1"):
        ProportionalPolicy(target, gain=-1.0, action_bound=1.0)


def test_controllers_are_built_on_the_recipes_size():
    cfg = load_config("L22_local", ["env.L=44", "env.N=128", "env.n_actuators=16", "env.n_sensors=16"])
    lqr = make_controller("lqr", cfg)
    assert lqr.gain.shape == (128, 16)   # one column per actuator on the 128-point grid
    p = make_controller("proportional", cfg, gain=1.5)
    assert p.sensor_target.shape == (16,) and p.gain == 1.5 and p.bound == 1.0
    assert make_controller("none", cfg).n_actuators == 16
    with pytest.raises(ValueError, match="4 actuators, 8 sensors"):
        make_controller("proportional", load_config("E2_sensors", ["env.n_sensors=8"]))


def test_local_proportional_control_holds_v0_and_the_tuning_takes_the_validation_best():
    cfg = load_config("L22_local")
    r = feedback_reference(cfg, "proportional", n=4, values=(0.0, 1.0), tune_n=4, t_end=15.0)
    # k = 0 is no control: the chaotic field never stays at v = 0; k = 1 holds it from every start
    assert [t["gain"] for t in r["tuning"]] == [0.0, 1.0] and r["tuning"][0]["successes"] == 0
    assert r["tuning"][1]["successes"] == 4 and r["gain"] == 1.0
    assert r["successes"] == 4 and r["within"] == 4 and max(r["time_to_target"]) < 10
    assert max(r["final_distance"]) < 0.01   # converging: the uncontrolled field stays near RMS 1
    with pytest.raises(ValueError, match="law=none takes no parameter"):
        feedback_reference(cfg, "none", n=2, values=(2.0,))
    with pytest.raises(ValueError, match="unknown feedback law 'pid'"):
        feedback_reference(cfg, "pid", n=2)


def test_cli_feedback_writes_a_reference_that_reference_combines(tmp_path, capsys):
    paths = []
    for law in ("none", "lqr"):
        assert main(["feedback", f"law={law}", "recipe=E2_sensors", "n=2", "t_end=10", "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["command"] == f"ks-torchrl feedback law={law} recipe=E2_sensors n=2 t_end=10 --json"
        assert out["law"] == law and len(out["time_to_target"]) == 2 and out["target"] == "E2"
        paths.append(tmp_path / f"{law}.json")
        paths[-1].write_text(json.dumps(out))
    assert main(["reference", f"inputs={paths[0]},{paths[1]}", "--json"]) == 0
    best = json.loads(capsys.readouterr().out)
    assert best["n"] == 2 and set(best["references"]) == {str(p) for p in paths}
    assert main(["feedback", "values=1,x"]) == 2
    err = capsys.readouterr().err.strip()
    assert "values='1,x'" in err and len(err.splitlines()) == 1
