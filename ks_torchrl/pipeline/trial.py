"""One trial of a sweep (:mod:`ks_torchrl.analysis.sweep`): a ``ks-torchrl train`` subprocess in the
trial's run folder, from its checkpoint where it has one.

This is what runs in a Ray worker, so it imports only the standard library and Ray Tune: the
training's own process imports torch and the rest, and the sweep's driver reads the finished run
folder for the tables. A subprocess, not ``train`` in the worker, because Tune runs a function
trainable in a thread, where no signal handler can be installed: the run's pre-emption handling,
lock and checkpoints then work as for ``ks-torchrl train``.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from ray import tune

from .faults import PARENT_ENV, lock_holder

#: A file in the sweep's folder while a SIGTERM stops it: no trial starts a training then.
STOPPING = "stopping"


def resumable(run: Path) -> bool:
    """Whether the run folder has a checkpoint to resume (of DDPG/TD3, APG or the distillation:
    ``checkpoints/*.pt``)."""
    return any((run / "checkpoints").glob("*.pt"))


def set_aside(run: Path) -> Path:
    """A run folder that died before its first checkpoint: moved to ``<trial>.failed-<k>``, kept
    (refused while a training holds it)."""
    if lock_holder(run) is not None:
        raise RuntimeError(f"{run} is in use by process {lock_holder(run)}")
    k = 1
    while run.with_name(f"{run.name}.failed-{k}").exists():
        k += 1
    return run.rename(run.with_name(f"{run.name}.failed-{k}"))


def train_command(t: dict, trials_dir: Path, threads: int) -> list[str]:
    """The ``train`` arguments of trial ``t``: a fresh run, or ``resume=`` of its checkpoint."""
    run = trials_dir / t["trial"]
    if resumable(run):
        return ["train", f"resume={run}"]
    if run.exists():
        set_aside(run)
    return ["train", f"recipe={t['recipe']}", *t["overrides"], f"seed={t['seed']}", f"threads={threads}",
            f"run_dir={trials_dir}", f"name={t['trial']}"]


def finished(run: Path) -> bool:
    """Whether the run folder holds a complete ``eval.json`` (one that cannot be read is moved
    aside as ``eval.json.unreadable``, and the run resumes)."""
    path = run / "eval.json"
    if not path.is_file():
        return False
    try:
        json.loads(path.read_text())
        return True
    except (OSError, ValueError):
        path.replace(run / "eval.json.unreadable")
        return False


def run_trial(config: dict) -> None:
    """Tune's function trainable (``config``: ``trial``, ``sweep``, ``threads``, ``cwd``): the training
    as a subprocess, in the sweep's working folder where this node has it (relative paths in
    overrides then mean what they meant to the sweep), its output appended to
    ``trials/<trial>.log``, then its counters reported to Tune. A training that does not end with
    its evaluation raises, and Tune retries the trial."""
    t, sweep, threads = config["trial"], Path(config["sweep"]), int(config["threads"])
    cwd = config.get("cwd") if config.get("cwd") and Path(config["cwd"]).is_dir() else str(sweep)
    trials_dir = sweep / "trials"
    run, log_path = trials_dir / t["trial"], trials_dir / f"{t['trial']}.log"
    if (sweep / STOPPING).exists():
        raise RuntimeError(f"trial {t['trial']}: the sweep is stopping, no training started")
    if not finished(run):
        args = train_command(t, trials_dir, threads)
        env = {**os.environ, PARENT_ENV: str(os.getpid()), "OMP_NUM_THREADS": str(threads),
               "MKL_NUM_THREADS": str(threads), "PYTHONUNBUFFERED": "1"}
        with open(log_path, "a") as log:
            log.write(f"# {time.strftime('%Y-%m-%d %H:%M:%S')} ks-torchrl {' '.join(args)}\n")
            log.flush()
            # a session of its own: out of the Ray worker's process group, which Ray SIGKILLs
            proc = subprocess.Popen([sys.executable, "-m", "ks_torchrl", *args], stdout=log,
                                    stderr=subprocess.STDOUT, env=env, cwd=cwd, start_new_session=True)
            code = proc.wait()
        if code != 0 or not finished(run):
            raise RuntimeError(f"trial {t['trial']}: ks-torchrl train exited with {code} (log: {log_path})")
    result = json.loads((run / "eval.json").read_text())
    tune.report({"successes": result["successes"], "n": result["n"], "frames": result.get("frames", 0),
                 "updates": result.get("updates", 0)})


__all__ = ["STOPPING", "finished", "resumable", "run_trial", "set_aside", "train_command"]
