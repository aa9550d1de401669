"""Figure commands end to end on the shipped policies, with short runs."""
import json

import pytest

from ks_torchrl.analysis import experiments as X
from ks_torchrl.cli import main
from ks_torchrl.analysis.figures import EXPERIMENTS, make_figures

PNG = b"\x89PNG\r\n\x1a\n"


def test_make_figures_writes_every_figure_and_the_summary(tmp_path):
    result = make_figures("E2", tmp_path, n=2, t_end=3.0, t_uncontrolled=10.0, log=lambda *a: None,
                          noise_levels=(0.0, 0.1), delay_levels=(0, 2), ecdf_n=3)
    names = {"uncontrolled.png", "closed_loop_E2.png", "baselines_E2.png", "noise_delay_E2.png",
             "time_ecdf_E2.png", "transitions.png", "robustness_E3.png", "summary.json", "summary.csv"}
    assert {p.name for p in tmp_path.iterdir()} == names
    for name in names - {"summary.json", "summary.csv"}:
        data = (tmp_path / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000, name
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert {r["controller"] for r in summary["rows"]} == set(X.COMPARED)
    none = next(r for r in summary["rows"] if r["controller"] == "none")
    assert none["actuation_energy"] == 0 and none["successes"] == 0
    assert set(result["written"]) >= {"transitions", "robustness_E3", "noise_delay_E2"}


def test_controllers_share_initial_conditions():
    runs = {c: X.closed_loop("E2", c, n=3, t_on=2.0, t_end=1.0) for c in ("ddpg", "lqr", "none")}
    first = [r["state"][:, 0] for r in runs.values()]
    assert all((f == first[0]).all() for f in first)
    # control is off until t_on: identical trajectories up to the switch
    on = int(2.0 / 0.25)
    assert (runs["lqr"]["state"][:, on] == runs["none"]["state"][:, on]).all()
    assert not (runs["lqr"]["state"][:, -1] == runs["none"]["state"][:, -1]).all()


def test_cli_figures_rejects_unknown_arguments_and_experiments(tmp_path, capsys):
    with pytest.raises(SystemExit, match="unknown arguments"):
        main(["figures", "colour=red"])
    assert main(["figures", f"out={tmp_path}", "experiments=spacetime"]) == 2
    assert "unknown experiments" in capsys.readouterr().err
    assert main(["figures", f"out={tmp_path}", "target=E7"]) == 2
    assert main(["figures", f"out={tmp_path}", "experiments=uncontrolled", "t_uncontrolled=5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["written"]["uncontrolled"].endswith("uncontrolled.png")
    assert set(EXPERIMENTS) >= {"uncontrolled", "summary"}


def test_burgers_figures_from_the_shipped_policy(tmp_path):
    result = make_figures("burgers", tmp_path, n=2, t_end=3.0, log=lambda *a: None)
    assert {p.name for p in tmp_path.iterdir()} == {"closed_loop_burgers.png", "baselines_burgers.png",
                                                    "summary_burgers.json"}
    assert {r["controller"] for r in result["summary"]["rows"]} == set(X.COMPARED)


def test_the_local_policy_at_its_size_and_at_another_beside_the_uncontrolled_field(tmp_path):
    """The shipped L200 policy (80 actuators) on the L500 plant (200): from the same start the
    uncontrolled field stays chaotic and the policy, switched on at t = 1, brings it below the
    success distance within 2 time units, at both sizes."""
    from ks_torchrl.analysis.figures import fig_at_size

    results = [X.at_size("L200", plant, t_on=1.0, t_end=2.0) for plant in (None, "L500")]
    assert [(r["L"], r["n_actuators"], r["plant"]) for r in results] == [(200.0, 80, "L200"), (500.0, 200, "L500")]
    for r in results:
        assert r["none"]["state"].shape[-1] == r["ddpg"]["state"].shape[-1] == (256 if r["L"] == 200 else 640)
        assert r["none"]["distance"][0, -1] > 0.5 > 0.1 > r["ddpg"]["distance"][0, -1]
        assert abs(r["none"]["distance"][0, 0] - r["ddpg"]["distance"][0, 0]) < 1e-6   # the same start
    path = fig_at_size(results, tmp_path, "L200")
    assert path.endswith("at_size_L200.png") and (tmp_path / "at_size_L200.png").read_bytes().startswith(PNG)


def test_time_to_target_study_shares_starts_and_checks_its_reference(tmp_path):
    study = X.time_to_target_study("E2", controllers=("ddpg", "lqr"), n=3, t_end=30.0)
    assert set(study) == {"ddpg", "lqr"} and all(len(s["time_to_target"]) == 3 for s in study.values())
    ref = tmp_path / "E2_n3.json"
    ref.write_text(json.dumps({"target": "E2", "n": 5, "within": 1, "time_to_target": [1.0] * 5}))
    with pytest.raises(ValueError, match="n=5, not 'E2' with n=3"):
        X.time_to_target_study("E2", controllers=("lqr",), n=3, t_end=1.0, reference=ref)
    ref.write_text(json.dumps({"target": "E2", "n": 3, "within": 2, "time_to_target": [5.0, 15.0, None]}))
    out = X.time_to_target_study("E2", controllers=("lqr",), n=3, t_end=1.0, reference=ref)
    assert out["reference"]["successes"] == 2 and out["reference"]["time_to_target"][2] is None
