import json
import subprocess
import sys

import pytest

from ks_torchrl.analysis import bench
from ks_torchrl.cli import main


def test_solutions_json(capsys):
    assert main(["solutions", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == ["E1", "E2", "E3", "TW1", "TW2"]
    for r in rows:
        assert set(r) == {"name", "energy", "speed", "residual", "eigenvalues"}
        assert len(r["eigenvalues"]) == 8 and all(len(z) == 2 for z in r["eigenvalues"])


def test_lyapunov_json(capsys):
    assert main(["lyapunov", "--json", "--t-end", "10", "--trajectories", "2"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert len(result["exponents"]) == 4 and result["t_end"] == 10 and result["mean_energy"] > 0


def test_bench_rows_have_documented_keys():
    rows = bench.solver_throughput(batches=(4,), dtypes=("float64",), configs=(("fft", False), ("dense", False)),
                                   with_peers=False)
    assert set(rows[0]) >= {"batch", "dtype", "device", "backend", "compile", "steps_per_s", "baseline_steps_per_s"}
    assert [r["backend"] for r in rows] == ["fft", "dense"] and all(r["steps_per_s"] > 0 for r in rows)


def test_bench_gradient_rows_have_the_documented_keys():
    configs = {k: bench.GRADIENT_CONFIGS[k] for k in ("fft+autograd", "fft+adjoint")}
    rows = bench.gradient_throughput(batches=(2,), configs=configs, control_steps=3, with_peers=False)
    assert [(r["backend"], r["mode"]) for r in rows] == [(b, m) for b in configs for m in ("actions", "policy")]
    for r in rows:
        assert set(r) >= {"batch", "backend", "dtype", "mode", "fwd_steps_per_s", "fwd_bwd_steps_per_s"}
        assert r["fwd_steps_per_s"] > 0 and r["fwd_bwd_steps_per_s"] > 0 and r["fwd_bwd_vs_peer"] is None


def test_bench_size_rows_grow_with_the_domain():
    rows = bench.size_rows(lengths=(22.0, 50.0), batches=(2,), n_steps=2, frames=128, min_time=0.05)
    assert [(r["L"], r["N"], r["actuators"]) for r in rows] == [(22.0, 64, 8), (50.0, 64, 20)]
    for r in rows:
        assert r["frames_per_s_b2"] > 0 and r["updates_per_s"] > 0
        assert r["actuator_steps_per_s_b2"] == r["frames_per_s_b2"] * r["actuators"]
        assert r["replay_gb"] == r["row_bytes"] * r["buffer_rows"] / 1e9
    # a stored row holds each agent's observation, action, reward and done: it grows with the actuators
    assert rows[1]["row_bytes"] > 2 * rows[0]["row_bytes"]
    assert "replay GB" in bench.format_size(rows)


def test_bench_grids_rows_are_the_solver_on_each_grid():
    rows = bench.grid_rows(grids=((22.0, 64), (44.0, 128)), batches=(2,), n_steps=2, with_peers=False)
    assert [(r["L"], r["N"], r["batch"]) for r in rows] == [(22.0, 64, 2), (44.0, 128, 2)]
    assert all(r["steps_per_s"] > 0 and r["peer_steps_per_s"] is None and r["ratio"] is None for r in rows)
    assert "/ exponax" in bench.format_grids(rows)


def test_unknown_bench_suite_is_named(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["bench", "nope"])
    assert exit_.value.code != 0 and "nope" in capsys.readouterr().err


def test_public_api_resolves():
    import ks_torchrl

    missing = [name for name in ks_torchrl.__all__ if not hasattr(ks_torchrl, name)]
    assert not missing


@pytest.mark.parametrize("arg, message", [("n=0", "n must be a positive integer, got 0"),
                                          ("n=-3", "n must be a positive integer, got -3"),
                                          ("n=two", "n='two' is not an integer"),
                                          ("t_end=-1", "t_end must be positive, got -1.0"),
                                          ("target=E7", "unknown target 'E7'"),
                                          ("bank=training", "unknown bank 'training'; valid banks: evaluation, "
                                                            "validation, fresh")])
def test_evaluate_bad_input_is_one_line(arg, message, capsys):
    assert main(["evaluate", "checkpoint=E2", arg]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_evaluate_banks_are_different_starts(capsys):
    """bank= picks the attractor bank: the same policy from the validation or the fresh bank starts
    from other states than from the evaluation bank (its first distances differ)."""
    import torch

    from ks_torchrl.envs import BANKS
    from ks_torchrl.envs.systems import get_system

    banks = {name: get_system("ks").initial_bank(seed, "sirk3").bank for name, seed in BANKS.items()}
    assert len(set(BANKS.values())) == 3
    for a in banks:
        for b in banks:
            if a < b:  # no state shared between two banks
                assert torch.cdist(banks[a], banks[b]).min() > 1e-6
    assert main(["evaluate", "checkpoint=E2", "n=2", "t_end=1", "bank=fresh", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["bank"] == "fresh"


# -- ks-torchrl recipe --------------------------------------------------------------------------------
def test_recipe_json_is_load_config(capsys):
    from omegaconf import OmegaConf

    from ks_torchrl.pipeline.config import load_config

    assert main(["recipe", "E2", "env.num_envs=32", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["env"]["num_envs"] == 32
    assert printed == OmegaConf.to_container(load_config("E2", ["env.num_envs=32"]), resolve=True)


def test_recipe_yaml_and_recipe_key(capsys):
    from omegaconf import OmegaConf

    from ks_torchrl.pipeline.config import load_config

    assert main(["recipe", "recipe=E3", "optim.batch_size=64"]) == 0   # train's spelling of the name
    printed = OmegaConf.create(capsys.readouterr().out)
    assert printed == load_config("E3", ["optim.batch_size=64"])
    assert printed.env.target == "E3" and printed.optim.batch_size == 64


@pytest.mark.parametrize("args, message", [(["E2", "env.nope=1"], "'env.nope'"),
                                           (["E2", "env.num_envs=many"], "'env.num_envs'"),
                                           (["E2", "env.target=E7"], "env.target='E7' is not valid"),
                                           (["E9"], "unknown recipe 'E9'"),
                                           (["E2", "junk"], "override 'junk' is not of the form key=value"),
                                           (["E2", "recipe=E3"], "more than one recipe given: E2, E3"),
                                           (["smoke", "seed=-1"], "seed=-1 must be a non-negative integer"),
                                           (["smoke", "seed=1.5"], "'seed': Value '1.5'")])
def test_recipe_bad_input_is_one_line(args, message, capsys):
    assert main(["recipe", *args]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert message in err and len(err.splitlines()) == 1 and err.startswith("ks-torchrl recipe: ")
    assert captured.out == ""


def test_train_help_points_to_recipe(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["train", "--help"])
    assert exit_.value.code == 0
    assert "ks-torchrl recipe <name>" in " ".join(capsys.readouterr().out.split())


def test_train_rejects_what_it_used_to_drop(capsys):
    """``train target=E3`` trained E2 (target= was taken for evaluate's argument and dropped)."""
    assert main(["train", "target=E3"]) == 2
    err = capsys.readouterr().err.strip()
    assert "'target'" in err and len(err.splitlines()) == 1


def test_train_refuses_a_negative_seed_before_anything_is_built(tmp_path, capsys):
    """``train seed=-1`` ended in numpy's traceback after the run had started."""
    assert main(["train", "recipe=smoke", "seed=-1", f"run_dir={tmp_path / 'runs'}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "ks-torchrl train: seed=-1 must be a non-negative integer"
    assert not (tmp_path / "runs").exists()


# -- ks-torchrl evaluate starts= / save_starts= ---------------------------------------------------------
def test_evaluate_from_saved_starts_is_the_same_run(tmp_path, capsys):
    """save_starts= writes the (n, 64) float64 states the evaluation started from; starts= replays
    them: the same successes, times to target and final distances (t_end=30 so that some succeed)."""
    import numpy as np

    from ks_torchrl.envs import get_system

    path = tmp_path / "starts.npy"
    assert main(["evaluate", "checkpoint=E2", "n=8", "t_end=30", f"save_starts={path}", "--json"]) == 0
    bank_run = json.loads(capsys.readouterr().out)
    starts = np.load(path)
    assert starts.shape == (8, 64) and starts.dtype == np.float64
    bank = get_system("ks").initial_bank(1, "sirk3").bank.numpy()   # the evaluation bank's own states
    assert all((bank == row).all(-1).any() for row in starts)
    assert main(["evaluate", "checkpoint=E2", f"starts={path}", "t_end=30", "--json"]) == 0
    replay = json.loads(capsys.readouterr().out)
    assert replay["n"] == 8 and replay["starts"] == str(path)
    assert bank_run["successes"] > 0
    for key in ("successes", "time_to_target", "final_distance", "mean_action_norm"):
        assert replay[key] == bank_run[key], key


def test_evaluate_starts_n_takes_the_first_rows(tmp_path, capsys):
    import numpy as np

    from ks_torchrl.envs import get_system

    rows = get_system("ks").initial_bank(3, "sirk3").bank[:4].numpy()
    np.save(tmp_path / "mine.npy", rows)
    assert main(["evaluate", "checkpoint=E2", f"starts={tmp_path / 'mine.npy'}", "n=2", "t_end=1",
                 f"save_starts={tmp_path / 'used.npy'}", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n"] == 2
    assert (np.load(tmp_path / "used.npy") == rows[:2]).all()


def _bad_starts(tmp_path, kind):
    import numpy as np

    path = tmp_path / f"{kind}.npy"
    if kind == "shape":
        np.save(path, np.zeros((5, 63)))
    elif kind == "nan":
        states = np.zeros((3, 64))
        states[1, 7] = np.nan
        np.save(path, states)
    elif kind == "text":
        path.write_text("0 1 2 3\n")
    elif kind == "strings":
        np.save(path, np.array([["a"] * 64]))
    return path


@pytest.mark.parametrize("kind, message", [
    ("shape", "states must have shape (n, 64) (one start of the 64 grid values a row), got (5, 63)"),
    ("nan", "states must be finite: 1 non-finite value(s), the first nan in row 1, column 7"),
    ("missing", "no such file"),
    ("text", "not a .npy file"),
    ("strings", "the array must hold real numbers")])
def test_evaluate_bad_starts_is_one_line(tmp_path, kind, message, capsys):
    path = _bad_starts(tmp_path, kind)
    assert main(["evaluate", "checkpoint=E2", f"starts={path}", "t_end=1"]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert err.startswith(f"ks-torchrl evaluate: starts={path}: {message}"), err
    assert len(err.splitlines()) == 1 and captured.out == ""


def test_evaluate_starts_and_bank_exclusive(tmp_path, capsys):
    assert main(["evaluate", "checkpoint=E2", "starts=x.npy", "bank=fresh"]) == 2
    err = capsys.readouterr().err.strip()
    assert "both name the starts" in err and len(err.splitlines()) == 1


def test_evaluate_save_starts_folder_checked_first(tmp_path, capsys):
    assert main(["evaluate", "checkpoint=E2", "n=2", "t_end=1", f"save_starts={tmp_path / 'no' / 'x.npy'}"]) == 2
    err = capsys.readouterr().err.strip()
    assert "save_starts=" in err and "no such folder" in err and len(err.splitlines()) == 1


# -- start-up ------------------------------------------------------------------------------------------
def test_startup_silences_only_the_two_irrelevant_messages():
    """The two messages `ks-torchrl train` printed on every compiled run, raised at their source after
    the CLI's start-up; another FutureWarning and another log line of the same logger still show."""
    code = "\n".join([
        "import logging, warnings",
        "from ks_torchrl.cli import _quiet_startup",
        "_quiet_startup()",
        "import torch",
        "torch._dynamo.config.inline_inbuilt_nn_modules",          # the FutureWarning
        "log = logging.getLogger('torch.utils.cpp_extension')",
        "log.warning(\"No CUDA runtime is found, using CUDA_HOME='%s'\", '/usr/local')",
        "import torch.utils.cpp_extension",      # logs it itself on a CPU machine where nvcc is found
        "warnings.warn('another future warning', FutureWarning)",
        "log.warning('another cpp_extension line')",
    ])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "inline_inbuilt_nn_modules" not in out.stderr and "CUDA_HOME" not in out.stderr
    assert "another future warning" in out.stderr and "another cpp_extension line" in out.stderr


def test_evaluate_against_a_reference_counts_and_ratios_start_by_start(tmp_path, capsys):
    """reference= compares per start with a reference JSON of the same starts: a reference twice as
    fast on every start gives ratio 2; a reference of another size is one line."""
    assert main(["evaluate", "checkpoint=E2", "n=6", "t_end=30", "--json"]) == 0
    own = json.loads(capsys.readouterr().out)
    half = [None if t is None else t / 2 for t in own["time_to_target"]]
    ref = tmp_path / "ref.json"
    ref.write_text(json.dumps({"target": "E2", "n": 6, "time_to_target": half}))
    assert main(["evaluate", "checkpoint=E2", "n=6", "t_end=30", f"reference={ref}", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)["reference"]
    reached = sum(t is not None for t in own["time_to_target"])
    assert reached > 0 and r["both_reached"] == reached and r["ratio_median"] == pytest.approx(2.0)
    assert r["reference_within"] == sum(t is not None and t <= 20 for t in half) and r["faster"] == 0
    assert r["within"] == own["successes"]
    assert main(["evaluate", "checkpoint=E2", "n=5", "t_end=30", f"reference={ref}"]) == 2
    err = capsys.readouterr().err
    assert "the reference has 6 per-start times, the evaluation 5 starts" in err and err.count("\n") == 1


def test_optimal_on_the_fresh_bank_starts_where_evaluate_does(capsys):
    """bank=fresh: the optimiser starts from the states of ``evaluate bank=fresh`` (its first
    iterate, zero actuation for one control step, lands where the plant takes those states), and a
    warm start there is refused in one line."""
    import torch

    from ks_torchrl.analysis.optimal import open_loop_optimal
    from ks_torchrl.envs import make_env
    from ks_torchrl.pipeline.evaluate import evaluate_policy, load_policy

    cfg, actor, _ = load_policy("E2")
    cfg.env.compile_gradient = False   # eager: the compilation is tested in solver/
    r = open_loop_optimal(cfg, n=3, horizon=0.25, iters=1, bank_seed=3)
    plant = make_env(cfg, batch=1, train=False).base_env.plant
    for bank_seed, same in ((3, True), (1, False)):
        starts = evaluate_policy(cfg, actor, n=3, t_end=0.25, bank_seed=bank_seed, return_starts=True)["starts"]
        d = plant.distance(plant.step(starts, torch.zeros(3, 4, dtype=starts.dtype)))[..., 0]
        assert torch.allclose(d, torch.tensor(r["final_distance"], dtype=d.dtype), atol=1e-10) == same
    assert main(["optimal", "target=E2", "n=2", "horizon=0.5", "iters=1", "bank=fresh", "env.compile_gradient=false",
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["bank"] == "fresh"
    assert main(["optimal", "target=E2", "n=3", "bank=fresh", "warm_start=E2"]) == 2
    assert "warm_start= runs on the evaluation bank" in capsys.readouterr().err


# -- the options' schema ---------------------------------------------------------------------------------
def test_words_set_typed_options_and_the_rest_stays_in_order():
    from dataclasses import MISSING, dataclass

    from ks_torchrl.cli.options import Command, OptionError, option, parse_words

    @dataclass
    class Probe(Command):
        name = "probe"
        rest = "recipe overrides"
        leading = ("path",)
        path: str = option(MISSING, "a file", metavar="file")
        n: int = option(3, "a count")
        lr: float | None = option(None, "a rate")
        mode: str = option("a", "a mode", choices=("a", "b"))

    options, rest = parse_words(Probe, ["x${y}.npy", "env.k=1", "n=7", "lr=1e-3", "junk"])
    assert (options.path, options.n, options.lr, options.mode) == ("x${y}.npy", 7, 0.001, "a")
    assert rest == ["env.k=1", "junk"]
    for words, message in ((["p", "n=two"], "n='two' is not an integer"),
                           (["p", "lr=fast"], "lr='fast' is not a number"),
                           (["p", "mode=c"], "mode='c' is not valid; valid values: a, b"),
                           (["p", "n=1", "n=2"], "more than one n given: 1, 2"),
                           (["p", "path=q"], "more than one path given: p, q")):
        with pytest.raises(OptionError) as err:
            parse_words(Probe, words)
        assert str(err.value) == message
    with pytest.raises(SystemExit, match=r"probe needs path=<file>"):
        parse_words(Probe, ["n=1"])


def test_help_lists_each_key_with_its_default_and_help(capsys):
    from ks_torchrl.cli.references import Optimal

    with pytest.raises(SystemExit) as exit_:
        main(["optimal", "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert "iters=400" in out and "optimiser iterations" in out and "warm_start=<policy>" in out
    assert all(f"  {name}=" in out for name in Optimal.__dataclass_fields__)
    with pytest.raises(SystemExit):
        main(["lyapunov", "--help"])
    assert "--t-end T_END" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["figures", "t_end=abc"], "ks-torchrl figures: t_end='abc' is not a number"),
    (["mpc", "replan=2"], "ks-torchrl mpc: replan=2 is not valid; valid values: 0, 1"),
    (["evaluate", "checkpoint=E2", "n=1", "n=2"], "ks-torchrl evaluate: more than one n given: 1, 2")])
def test_a_bad_option_is_one_line_before_anything_runs(args, message, capsys):
    assert main(args) == 2
    captured = capsys.readouterr()
    assert captured.err.strip() == message and captured.out == ""


def test_unknown_words_and_bad_flag_values_are_usage_errors(capsys):
    with pytest.raises(SystemExit, match=r"unknown arguments \['colour=red'\]; reference takes inputs=, within="):
        main(["reference", "colour=red"])
    with pytest.raises(SystemExit) as exit_:
        main(["lyapunov", "--scheme", "rk4"])
    assert exit_.value.code == 2 and "'rk4'" in capsys.readouterr().err
