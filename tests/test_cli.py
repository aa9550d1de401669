import json
import subprocess
import sys

import pytest

from ks_torchrl.analysis import bench
from ks_torchrl.cli import main


def run_cli(*args):
    out = subprocess.run([sys.executable, "-m", "ks_torchrl.cli", *args], capture_output=True, text=True, timeout=300)
    return out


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
    rows = bench.solver_throughput(batches=(4,), dtypes=("float64",), configs=(("fft", False), ("dense", False)))
    assert set(rows[0]) >= {"batch", "dtype", "device", "backend", "compile", "steps_per_s", "baseline_steps_per_s"}
    assert [r["backend"] for r in rows] == ["fft", "dense"] and all(r["steps_per_s"] > 0 for r in rows)


def test_unknown_bench_suite_is_named():
    out = run_cli("bench", "nope")
    assert out.returncode != 0 and "nope" in out.stderr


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
