"""`ks-torchrl train` with its output to pipes (a log file, a cluster job): progress lines instead of
tqdm's bar, no irrelevant start-up warnings, and the recipe that `ks-torchrl recipe` prints.

One short compiled smoke run (compile=true: the compiled loss is what raised tensordict's
FutureWarning and imported torch's cpp_extension, which logged the CUDA_HOME line) serves all
checks, in one test: a module-scoped fixture would run it once in each xdist worker that takes
one of several tests.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

#: one hidden layer each: 15 kernels for Inductor to compile against the smoke nets' 19 (28 s of the
#: run against 34 s on one thread, an empty cache)
ARGS = ["recipe=smoke", "compile=true", "logger.progress_every_s=0.001", "logger.backend=none",
        "collector.total_frames=120", "collector.init_random_frames=40", "network.actor_hidden=[8]",
        "network.actor_activations=[tanh]", "network.critic_hidden=[8]", "network.critic_activations=[swish]"]


def _command():
    script = Path(sys.executable).with_name("ks-torchrl")   # the installed entry point, as a user runs it
    return [str(script)] if script.exists() else [sys.executable, "-m", "ks_torchrl.cli"]


@pytest.mark.timeout(150)   # a compiled run in a process of its own
def test_a_run_to_pipes_logs_progress_without_startup_warnings_and_its_recipe_is_what_recipe_prints(tmp_path, capsys):
    from ks_torchrl.cli import main

    env = {k: v for k, v in os.environ.items() if k not in ("FORCE_COLOR", "PYTHONWARNINGS")}
    out = subprocess.run([*_command(), "train", *ARGS, f"run_dir={tmp_path}", "--json"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, timeout=300, env=env,
                         start_new_session=True)
    assert out.returncode == 0, out.stderr[-3000:]
    # progress lines, not tqdm's bar redrawn into the log; stdout holds the result document only
    lines = [line for line in out.stderr.splitlines() if line.startswith("frames ") and "updates/s" in line]
    assert lines, f"no progress line in stderr:\n{out.stderr[-3000:]}"
    assert lines[-1].startswith("frames 120/120 (100 %)")
    assert "\r" not in out.stderr
    json.loads(out.stdout)
    # no irrelevant start-up warnings
    assert "FutureWarning" not in out.stderr, out.stderr[-3000:]
    assert "CUDA_HOME" not in out.stderr, out.stderr[-3000:]
    # the run's config.yaml (the recipe train used) is what `ks-torchrl recipe` prints for the same arguments
    assert main(["recipe", *ARGS, f"run_dir={tmp_path}"]) == 0
    assert capsys.readouterr().out == (tmp_path / "smoke" / "config.yaml").read_text()
