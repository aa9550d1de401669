"""`ks-torchrl train` with its output to pipes (a log file, a cluster job): progress lines instead of
tqdm's bar, no irrelevant start-up warnings, and the recipe that `ks-torchrl recipe` prints.

One short compiled smoke run (compile=true: the compiled loss is what raised tensordict's
FutureWarning and imported torch's cpp_extension, which logged the CUDA_HOME line) serves all tests.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ARGS = ["recipe=smoke", "compile=true", "logger.progress_every_s=0.001", "logger.backend=none",
        "collector.total_frames=120", "collector.init_random_frames=40"]


def _command():
    script = Path(sys.executable).with_name("ks-torchrl")   # the installed entry point, as a user runs it
    return [str(script)] if script.exists() else [sys.executable, "-m", "ks_torchrl.cli"]


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("runs")
    env = {k: v for k, v in os.environ.items() if k not in ("FORCE_COLOR", "PYTHONWARNINGS")}
    out = subprocess.run([*_command(), "train", *ARGS, f"run_dir={run_dir}", "--json"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, timeout=600, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    return out, run_dir


def test_progress_lines_when_not_a_terminal(smoke_run):
    out, _ = smoke_run
    lines = [line for line in out.stderr.splitlines() if line.startswith("frames ") and "updates/s" in line]
    assert lines, f"no progress line in stderr:\n{out.stderr[-3000:]}"
    assert lines[-1].startswith("frames 120/120 (100 %)")
    assert "\r" not in out.stderr            # no tqdm bar redrawn into the log
    json.loads(out.stdout)                   # stdout holds the result document only


def test_no_irrelevant_startup_warnings(smoke_run):
    out, _ = smoke_run
    assert "FutureWarning" not in out.stderr, out.stderr[-3000:]
    assert "CUDA_HOME" not in out.stderr, out.stderr[-3000:]


def test_recipe_command_prints_the_runs_config(smoke_run, capsys):
    """The run's config.yaml (the recipe train used) is what `ks-torchrl recipe` prints for the same arguments."""
    from ks_torchrl.cli import main

    _, run_dir = smoke_run
    assert main(["recipe", *ARGS, f"run_dir={run_dir}"]) == 0
    assert capsys.readouterr().out == (run_dir / "smoke" / "config.yaml").read_text()
