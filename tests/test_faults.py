"""Faults of long runs on shared machines and clusters, with real signals, processes and write limits:
pre-emption (SIGTERM) and resume, a collector worker killed or stopped, the training process
killed, a file-size limit while a checkpoint is written, two processes on one run folder,
non-finite model-based steps, memory.

Every run starts in its own session (process group); the suite's fixtures kill the group at each
test's teardown, and the fault tests check that no process of the run outlives it. The runs are
forked from the suite's server with the package imported (``forkserver.py``): a process of its
own, with its own signals, limits and exit status, without the start's imports."""
import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

import forkserver
from ks_torchrl.pipeline.checkpoint import TRAINING_FORMAT, load_checked

CLI = [sys.executable, "-m", "ks_torchrl.cli"]
pytestmark = pytest.mark.timeout(150)   # whole runs in processes of their own
SMOKE = ["recipe=smoke", "logger.backend=none", "eval.every_frames=400", "eval.validation_n=2", "checkpoint_every=400"]


WORKERS = ["collector.backend=process", "collector.num_workers=2", "exploration.param_noise=false"]
# forked workers start in a fraction of a second where spawned ones import torch again (about 8 s of
# CPU a worker); the watchdog does not depend on the start method, and the killed-worker test keeps
# TorchRL's default, spawn
FORKED = WORKERS + ["collector.start_method=fork"]


def _start(args, **kwargs):
    kwargs.setdefault("start_new_session", True)
    return forkserver.Popen(CLI + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)


def _run(args, timeout: float = 120.0, **kwargs):
    return forkserver.run(CLI + args, capture_output=True, text=True, timeout=timeout, start_new_session=True,
                          **kwargs)


def _wait_for(proc, needle: str, timeout: float = 60.0) -> list:
    """Lines of ``proc``'s stderr up to the first one holding ``needle``."""
    lines, t0 = [], time.time()
    while time.time() - t0 < timeout:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if needle in line:
            return lines
    raise AssertionError(f"{needle!r} never appeared:\n{''.join(lines)}")


def _finish(proc, timeout: float = 60.0):
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def _resume(run: Path, lines=None) -> dict:
    """``train resume=<run>`` in this process (the faults themselves need processes of their own; a
    resume does not, and a process costs about 7 s of imports)."""
    from ks_torchrl.pipeline.train import train

    return train("smoke", [f"resume={run}"], log=(lines.append if lines is not None else lambda *a: None))


def _counters(run: Path) -> dict:
    ckpt = load_checked(run / "checkpoints" / "ddpg.pt", TRAINING_FORMAT)
    return {k: ckpt[k] for k in ("frames", "updates", "batches", "validations")}


def test_sigterm_checkpoints_and_resume_completes_as_the_uninterrupted_run(tmp_path):
    args = SMOKE + ["collector.total_frames=1200", "logger.progress_every_s=0.01"]
    from ks_torchrl.pipeline.train import train

    whole = train("smoke", [*args[1:], f"run_dir={tmp_path / 'whole'}"], log=lambda *a: None)   # args[0]: recipe=
    proc = _start(["train", *args, f"run_dir={tmp_path / 'cut'}"])
    _wait_for(proc, "frames 4")   # a progress line of the loop: the run is past its start
    proc.send_signal(signal.SIGTERM)
    code, _, err = _finish(proc)
    run = tmp_path / "cut" / "smoke"
    assert code == 128 + signal.SIGTERM, err[-2000:]
    last = err.strip().splitlines()[-1]
    assert "stopped by SIGTERM" in last and f"resume with: ks-torchrl train resume={run}" in last, last
    stopped = _counters(run)
    assert 0 < stopped["frames"] < 1200
    result = _resume(run)
    assert _counters(run) == _counters(tmp_path / "whole" / "smoke")
    assert result["frames"] == 1200 and result["validations"] == whole["validations"] == 3
    # wherever the signal fell (mid-episode as a rule), the resumed run is the uninterrupted one bit for bit
    from test_reproducible import assert_same_run
    assert_same_run(whole, result, (tmp_path / "whole" / "smoke", run), ("policy.pt", "policy_best.pt"))


def test_sigterm_in_the_apg_stage_and_resume(tmp_path):
    args = ["recipe=smoke", "logger.backend=none", "stages=[apg]", "apg.iterations=150", "apg.batch=2",
            "apg.horizon=0.5", "apg.validate_every=0", f"run_dir={tmp_path}"]
    proc = _start(["train", *args])
    _wait_for(proc, "apg iteration 10:")
    proc.send_signal(signal.SIGTERM)
    code, _, err = _finish(proc)
    assert code == 128 + signal.SIGTERM, err[-2000:]
    assert "stopped by SIGTERM at APG iteration" in err.strip().splitlines()[-1]
    run = tmp_path / "smoke"
    done = load_checked(run / "checkpoints" / "apg.pt", TRAINING_FORMAT)["loop_iteration"]
    assert 10 < done < 150
    lines = []
    assert _resume(run, lines)["updates"] == 150
    assert any(f"APG iteration {done}" in line for line in lines)


def test_sigterm_stops_the_optimiser_with_its_best_so_far(tmp_path):
    proc = _start(["optimal", "target=E2", "n=2", "horizon=2", "iters=100000", "env.compile_gradient=false", "--json"])
    _wait_for(proc, "iteration 50:")
    proc.send_signal(signal.SIGTERM)
    code, out, err = _finish(proc)
    assert code == 128 + signal.SIGTERM, err[-2000:]
    result = json.loads(out)
    assert result["interrupted"] == "SIGTERM" and 50 <= result["iters_done"] < 100000
    assert len(result["time_to_target"]) == 2 and len(result["objective"]) == result["iters_done"]


def _children(pid: int) -> list:
    out = subprocess.run(["ps", "-ww", "-o", "pid=,args=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [(int(line.split(None, 1)[0]), line.split(None, 1)[1]) for line in out.strip().splitlines() if line.strip()]


def _workers(lines) -> list:
    """The worker processes a run's log names (``collector workers: processes <pid>, <pid>``)."""
    line = next(line for line in lines if line.startswith("collector workers: processes "))
    workers = [int(pid) for pid in line.split("processes ", 1)[1].split(";")[0].split(", ")]
    assert len(workers) == 2, line
    return workers


def test_a_killed_collector_worker_stops_the_run_in_one_line_and_resume_completes(tmp_path, survivors):
    # forked workers: the run and its resume start two each, and a spawned one first spends about 6 s of
    # CPU on its imports (spawned workers collect in agents/test_collectors.py; the death is found alike)
    args = SMOKE + ["collector.total_frames=800", *FORKED, "logger.progress_every_s=0.01", f"run_dir={tmp_path}"]
    proc = _start(["train", *args])
    os.kill(_workers(_wait_for(proc, "frames 4"))[0], signal.SIGKILL)
    t0 = time.monotonic()
    code, _, err = _finish(proc)
    last = err.strip().splitlines()[-1]
    run = tmp_path / "smoke"
    assert code == 75, err[-3000:]
    assert time.monotonic() - t0 < 60
    assert "collector worker 0" in last and "exit code -9" in last and f"resume={run}" in last, last
    assert not survivors()   # the other worker ended with its run
    assert 0 < _counters(run)["frames"] < 800   # the checkpoint of the last whole batch
    assert _resume(run)["frames"] == 800


def test_a_stopped_worker_does_not_make_the_run_deaf_to_a_sigterm_of_its_process_group(tmp_path, survivors):
    # SLURM and a terminal signal the whole process group: the running worker dies of it too, the
    # stopped one (a frozen node) never answers again; the run still stops in one line with a checkpoint
    args = SMOKE + ["collector.total_frames=1200", *FORKED, "logger.progress_every_s=0.01", f"run_dir={tmp_path}"]
    proc = _start(["train", *args])
    os.kill(_workers(_wait_for(proc, "frames 4"))[1], signal.SIGSTOP)
    time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGTERM)
    t0 = time.monotonic()
    code, _, err = _finish(proc)
    run = tmp_path / "smoke"
    assert code == 128 + signal.SIGTERM, err[-3000:]   # a stop, not a lost worker
    assert time.monotonic() - t0 < 60
    last = err.strip().splitlines()[-1]
    assert "stopped by SIGTERM" in last and f"resume={run}" in last, last
    assert not survivors()   # the stopped worker was killed, not left behind
    assert 0 < _counters(run)["frames"] < 1200   # its checkpoint (resume= is the killed worker's test's)


def test_a_stuck_worker_ends_the_run_after_the_stall_limit(tmp_path, survivors):
    args = SMOKE + ["collector.total_frames=4000", *FORKED, "logger.progress_every_s=0.01",
                    "collector.stall_floor_s=2", "collector.stall_factor=5", f"run_dir={tmp_path}"]
    proc = _start(["train", *args])
    os.kill(_workers(_wait_for(proc, "frames 4"))[0], signal.SIGSTOP)
    t0 = time.monotonic()
    code, _, err = _finish(proc)
    assert code == 75, err[-3000:]
    assert time.monotonic() - t0 < 30
    last = err.strip().splitlines()[-1]
    assert "collector worker is stuck" in last and "collector.stall_floor_s=2" in last and "resume=" in last, last
    assert not survivors()
    assert 0 < _counters(tmp_path / "smoke")["frames"] < 4000


def test_the_workers_end_when_their_run_is_killed(tmp_path, survivors):
    args = SMOKE + ["collector.total_frames=400000", *FORKED, "logger.progress_every_s=0.01", f"run_dir={tmp_path}"]
    proc = _start(["train", *args])
    workers = _workers(_wait_for(proc, "frames 4"))
    proc.send_signal(signal.SIGKILL)   # no handler runs: only the workers' own watch can end them
    proc.communicate(timeout=30)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and any(pid in {p for p, _, _ in survivors()} for pid in workers):
        time.sleep(0.2)
    assert not survivors()


def test_a_file_size_limit_keeps_the_previous_checkpoint(tmp_path):
    from ks_torchrl.pipeline.train import train

    train("smoke", [*SMOKE[1:], "collector.total_frames=400", f"run_dir={tmp_path / 'a'}"], log=lambda *a: None)
    size = (tmp_path / "a" / "smoke" / "checkpoints" / "ddpg.pt").stat().st_size
    limit = size + 200 * 700   # room for the first checkpoint, not for the second (400 more rows of ~800 bytes)
    proc = _run(["train", *SMOKE, "collector.total_frames=800", f"run_dir={tmp_path / 'b'}"],
                rlimits={resource.RLIMIT_FSIZE: (limit, limit)})
    run = tmp_path / "b" / "smoke"
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "could not write" in last and "RLIMIT_FSIZE" in last and "previous one is intact" in last, last
    assert _counters(run)["frames"] == 400        # the previous checkpoint still loads
    assert [p.name for p in (run / "checkpoints").iterdir()] == ["ddpg.pt"]   # no partial file
    assert _resume(run)["frames"] == 800


def test_resume_of_a_live_run_refuses_and_after_a_sigkill_takes_over_the_lock_and_completes(tmp_path, capsys):
    from ks_torchrl.cli import main

    args = SMOKE + ["collector.total_frames=2400", "logger.progress_every_s=0.01", f"run_dir={tmp_path}"]
    first = _start(["train", *args])
    _wait_for(first, "frames 4")
    run = tmp_path / "smoke"
    assert main(["train", f"resume={run}"]) == 2   # the second process: this one
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and f"in use by process {first.pid}" in lines[0], lines
    assert first.poll() is None   # the first run goes on, unharmed
    _wait_for(first, "checkpoint at")
    first.send_signal(signal.SIGKILL)   # killed: no handler runs, its lock file stays behind, its flock is gone
    first.communicate(timeout=60)
    assert f"process {first.pid}" in (run / "run.lock").read_text()
    before = load_checked(run / "checkpoints" / "ddpg.pt", TRAINING_FORMAT)   # the latest checkpoint is complete
    assert 0 < before["frames"] < 2400
    lines = []
    result = _resume(run, lines)
    assert any("took over the lock" in line and str(first.pid) in line for line in lines), lines
    after = load_checked(run / "checkpoints" / "ddpg.pt", TRAINING_FORMAT)
    assert result["frames"] == after["frames"] == 2400 and after["updates"] > before["updates"]
    assert after["buffer"]["_storage"]["_len"] == 2400   # every frame, from before and after the kill


def test_non_finite_apg_steps_are_skipped_and_counted(monkeypatch, tmp_path):
    from ks_torchrl.pipeline.config import load_config
    from ks_torchrl.pipeline.stages import APGStage

    cfg = load_config("smoke", ["stages=[apg]", "logger.backend=none", "apg.batch=2", "apg.horizon=1.0",
                                "apg.validate_every=0"])
    trainer = APGStage(cfg, tmp_path, log=lambda *a: None)
    plant = trainer.env.base_env.plant
    step = plant.step
    monkeypatch.setattr(plant, "step", lambda v, a: step(v, a) * float("nan"))   # a blown-up loop
    before = [p.detach().clone() for p in trainer.actor.parameters()]
    stats = trainer.step()
    assert stats["skipped"] == 1 and trainer.algo.iterations == 0
    assert all(torch.equal(b, p) for b, p in zip(before, trainer.actor.parameters()))
    monkeypatch.setattr(plant, "step", step)
    assert trainer.step()["skipped"] == 1 and trainer.algo.iterations == 1
    with torch.no_grad():
        next(trainer.actor.parameters()).fill_(float("nan"))
    with pytest.raises(FloatingPointError, match="non-finite actor weights"):
        trainer.save_policy()
    assert not (tmp_path / "policy.pt").exists()


def test_non_finite_optimiser_iterates_are_skipped(monkeypatch):
    from ks_torchrl.analysis import optimal
    from ks_torchrl.pipeline.config import load_config

    calls = {"n": 0}
    real = optimal.closed_loop

    def sometimes_nan(*args, **kwargs):
        traj = real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 2:
            traj.distances = traj.distances * float("nan")
        return traj

    monkeypatch.setattr(optimal, "closed_loop", sometimes_nan)
    r = optimal.open_loop_optimal(load_config("E2_sensors", ["env.compile_gradient=false"]), n=2, horizon=1.0, iters=4)
    assert r["skipped"] == 1 and len(r["objective"]) == 3
    assert all(d == d for d in r["final_distance"])   # no NaN reaches the result


def test_resident_memory_is_logged_at_the_start_and_at_each_checkpoint(tmp_path):
    from ks_torchrl.pipeline.train import train

    lines = []
    result = train("smoke", [f"run_dir={tmp_path}", "logger.backend=none"], log=lines.append)
    memory = result["resident_memory_mb"]
    assert len(memory) >= 3 and memory[0][0] == 0 and all(rss > 50 for _, rss in memory)
    assert sum("resident memory" in line for line in lines) == len(memory)


def test_old_shipped_policy_names_still_load():
    from ks_torchrl.pipeline.evaluate import load_policy

    cfg, _, _ = load_policy("E2_seed")
    assert cfg.env.actuator_normalisation == "std"
