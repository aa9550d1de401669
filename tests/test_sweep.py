"""``ks-torchrl sweep`` on a local Ray and ``ks-torchrl report``: the grid's trials and tables, a
trial whose training is killed (retried from its checkpoint), a SIGTERM of the sweep and its
``resume=`` (only the unfinished trials run), the arguments refused before anything runs, and
the report of run folders written before runs recorded their overrides.

Each sweep runs in a process of its own, in its own session (forked from the suite's server with
the package imported, ``forkserver.py``); the suite's fixtures kill what a test leaves behind and
fail it if a process of the sweep survives."""
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import forkserver

pytest.importorskip("ray.tune")

from ks_torchrl.analysis import report  # noqa: E402
from ks_torchrl.analysis.sweep import SweepError, check, parse, split_values, trial_name  # noqa: E402
from ks_torchrl.pipeline.config import RecipeError  # noqa: E402
from ks_torchrl.pipeline.faults import lock_holder  # noqa: E402

CLI = [sys.executable, "-m", "ks_torchrl"]
#: long enough (about 2 s of loop a trial) for a kill or a SIGTERM to land inside the loop
FRAMES = ["collector.total_frames=1200"]
#: a checkpoint every 200 frames, no logger, no evaluation before the end
QUICK = ["checkpoint_every=200", "logger.backend=none", "logger.progress_every_s=0.01",
         "eval.every_frames=0"]


def _sweep(args, **kwargs):
    return forkserver.Popen(CLI + ["sweep", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, **kwargs)


def _wait(predicate, timeout: float, what: str, proc=None):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        found = predicate()
        if found:
            return found
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the sweep ended ({proc.returncode}) before {what}: {proc.stderr.read()[-3000:]}")
        time.sleep(0.1)
    raise AssertionError(f"{what} never happened")


def _in_loop(trials: Path, name: str):
    """The training's process id once the run has written its first checkpoint."""
    run = trials / name
    if (run / "checkpoints" / "ddpg.pt").is_file() and not (run / "eval.json").exists():
        return lock_holder(run)
    return None


def test_arguments_are_checked_before_anything_runs(tmp_path, capsys):
    assert split_values("0,0.5") == ["0", "0.5"] and split_values("[64,64],[32]") == ["[64,64]", "[32]"]
    assert trial_name("E1", ["buffer.reflect=0.5"], 2) == "E1_buffer.reflect=0.5_seed2"
    brackets, parens = (trial_name("E1", [f"network.actor_hidden={v}"], 2) for v in ("[64,64]", "(64,64)"))
    assert brackets.startswith("E1_network.actor_hidden=-64-64-_seed2_") and brackets != parens
    spec, resume = parse(["recipe=smoke,E2", "seeds=0,1,2", "env.action_cost=0.1,0.5"])
    assert (spec.recipes, spec.seeds, spec.grid, resume) == (["smoke", "E2"], [0, 1, 2], {"env.action_cost": ["0.1", "0.5"]}, "")
    assert len(spec.trials()) == 12
    spec, resume = parse(["resume=runs/s", "address=auto"])
    assert (resume, spec.address) == ("runs/s", "auto")
    for bad, message in [(["seeds=0,x"], "seeds='0,x'"), (["seeds=1,1"], "seeds=1,1 repeats a value"), (["seed=3"], "seed="),
                         (["threads=0"], "threads='0'"), (["env.action_cost="], "has no value"),
                         (["env.action_cost=0.1,"], "empty value"), (["resume=x", "seeds=0,1"], "seeds= cannot change"),
                         (["resume=x", "max_concurrent=1"], "max_concurrent= cannot change"),
                         (["env.action_cost=0.1,0.1"], "repeats a value"), (["recipe=E1,E1"], "repeats a value"),
                         (["seeds=0", "seeds=1"], "given twice")]:
        with pytest.raises(SweepError, match=message):
            parse(bad)
    with pytest.raises(RecipeError, match="trial smoke_env.bogus=1_seed0: .*env.bogus"):
        check(parse(["recipe=smoke", "env.bogus=1,2"])[0])
    from ks_torchrl.cli import main

    capsys.readouterr()
    assert main(["sweep", "recipe=smoke", "env.action_cost=0.1,oops", f"run_dir={tmp_path}"]) == 2
    err = capsys.readouterr().err
    assert "env.action_cost" in err and len(err.strip().splitlines()) == 1, err
    assert not any(tmp_path.iterdir())   # refused before the sweep's folder was made


@pytest.mark.timeout(420)
def test_a_killed_trial_is_retried_from_its_checkpoint_sigterm_stops_the_sweep_and_resume_completes_it(
        tmp_path, survivors, capsys):
    """The grid: 2 configurations (two action costs, 1200 frames each), two trials at once. The
    first one's training is SIGKILLed after its first checkpoint (Tune retries it; it resumes) while
    the other is held in its loop (SIGSTOP, so that it is still running whatever the machine's
    load); once the retry has ended, the held one goes on and the sweep gets SIGTERM; then
    ``resume=`` completes the unfinished trial only, and ``report`` gives the same tables. Each
    trial ends with the counters of an uninterrupted run (the same for both costs)."""
    from ks_torchrl.pipeline.train import train

    name = lambda cost: "_".join(["smoke", f"env.action_cost={cost}", *FRAMES, *QUICK, "seed0"])  # noqa: E731
    proc = _sweep(["recipe=smoke", "seeds=0", "env.action_cost=0.25,0.5", *FRAMES, *QUICK, f"run_dir={tmp_path}",
                   "name=s"])
    sweep, trials = tmp_path / "s", tmp_path / "s" / "trials"
    victim, long = name(0.25), name(0.5)
    pid = _wait(lambda: _in_loop(trials, victim), 200, "the trial's first checkpoint", proc)
    # the trainings at the sweep's priority, not Ray's default nice 15 for its workers
    assert os.getpriority(os.PRIO_PROCESS, pid) == os.getpriority(os.PRIO_PROCESS, 0)
    os.kill(pid, signal.SIGKILL)
    held = _wait(lambda: _in_loop(trials, long), 200, "the other trial's first checkpoint", proc)
    os.kill(held, signal.SIGSTOP)
    try:
        # the counters of an uninterrupted run, while the sweep retries the killed trial
        whole = train("smoke", [*FRAMES, *QUICK, "seed=0", f"run_dir={tmp_path / 'whole'}"], log=lambda *a: None)
        _wait(lambda: (trials / victim / "eval.json").is_file(), 200, "the killed trial's end", proc)
        assert _in_loop(trials, long) == held
    finally:
        os.kill(held, signal.SIGCONT)
    finished = (trials / victim / "eval.json").stat().st_mtime_ns
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 128 + signal.SIGTERM, err[-3000:]
    last = err.strip().splitlines()[-1]
    assert f"resume with: ks-torchrl sweep resume={sweep}" in last, last
    assert any("failed (attempt 1)" in line for line in err.splitlines())
    assert "stopped by SIGTERM" in (trials / f"{long}.log").read_text()   # its own checkpoint, not a kill
    assert "1 running trial(s) checkpointed" in last and not (trials / long / "eval.json").exists()
    deadline = time.monotonic() + 20   # Ray's workers end once its raylet has gone, not with the sweep at once
    while survivors() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not survivors()   # the trainings stopped with the sweep, as did Ray

    again = forkserver.run(CLI + ["sweep", f"resume={sweep}", "--json"], capture_output=True, text=True,
                           timeout=240, start_new_session=True)
    assert again.returncode == 0, again.stderr[-3000:]
    result = json.loads(again.stdout)
    assert len(result["trials"]) == 2 and len(result["configurations"]) == 2 and not result["failed"]
    assert (trials / victim / "eval.json").stat().st_mtime_ns == finished   # the finished trial did not run again
    log = (trials / f"{victim}.log").read_text()
    assert log.count("# ") == 2 and "resume=" in log.split("# ")[-1] and "resuming" in log, log[-2000:]
    log = (trials / f"{long}.log").read_text()
    assert log.count("# ") == 2 and "resume=" in log.split("# ")[-1], log[-2000:]
    for trial in (victim, long):   # as an uninterrupted run
        e = json.loads((trials / trial / "eval.json").read_text())
        assert (e["frames"], e["updates"]) == (1200, whole["updates"])
    assert sum(line.startswith("trial ") and "within 20" in line for line in again.stderr.splitlines()) >= 1

    rows = list(csv.DictReader((sweep / "results.csv").open()))
    assert [r["row"] for r in rows].count("trial") == 2 and [r["row"] for r in rows].count("configuration") == 2
    fields = {"recipe", "overrides", "seed", "within", "within_lo", "within_hi", "held", "time_median",
              "ratio_median", "ratio_p90", "train_wall_s", "commit"}
    assert fields <= set(rows[0])
    for config in result["configurations"]:   # one seed: its trial's figures (seeds: the test below)
        trial, = [t for t in result["trials"] if t["configuration"] == config["configuration"]]
        assert config["within_mean"] == config["within_min"] == trial["within"] and config["seeds"] == "0"
    assert (sweep / "within20.png").stat().st_size > 1000 and "| configuration |" in (sweep / "results.md").read_text()
    from ks_torchrl.cli import main   # the report of the folder, in this process (it reads files only)

    capsys.readouterr()
    assert main(["report", str(sweep), "--json"]) == 0
    regenerated = json.loads(capsys.readouterr().out)
    assert regenerated["trials"] == result["trials"] and regenerated["configurations"] == result["configurations"]


@pytest.mark.timeout(150)   # a whole (smoke) run
def test_report_of_a_run_folder_without_recorded_overrides(tmp_path):
    """A folder written before runs recorded their recipe and overrides: the configuration is what
    differs from its recipe now."""
    from omegaconf import OmegaConf

    from ks_torchrl.pipeline.train import train

    train("smoke", [f"run_dir={tmp_path}", "logger.backend=none", "env.action_cost=0.25", "seed=3"], log=lambda *a: None)
    run = tmp_path / "smoke"
    saved = OmegaConf.to_container(OmegaConf.load(run / "config.yaml"))
    assert saved["recipe"] == "smoke" and "env.action_cost=0.25" in saved["overrides"]
    row = report.run_folder_row(run)
    for key in ("recipe", "overrides"):
        saved.pop(key)
    OmegaConf.save(OmegaConf.create(saved), run / "config.yaml")
    old = report.run_folder_row(run)
    assert old["configuration"] == row["configuration"] == "smoke env.action_cost=0.25"
    assert old["seed"] == 3 and old["within"] == row["within"] and old["commit"] == row["commit"] != ""
    with pytest.raises(report.ReportError, match="neither a run folder"):
        report.collect([str(tmp_path / "nothing.txt")])


@pytest.mark.timeout(150)   # 128 starts
def test_report_of_shipped_policies_has_the_per_start_ratio(monkeypatch):
    """A policy evaluated here: the row, and its ratio against the per-start best reference."""
    from ks_torchrl.pipeline import evaluate

    calls = []
    real = evaluate.run_policy

    def short(cfg, actor, n, t_end, **kw):   # the protocol on fewer steps: the row's arithmetic is the same
        calls.append(n)
        return real(cfg, actor, n, 30.0, **kw)

    monkeypatch.setattr(evaluate, "run_policy", short)
    row, = report.collect(["E2"])
    reference = json.loads(report.reference_file("E2").read_text())["time_to_target"]
    assert calls == [128] and row["n"] == 128 and row["reference"] == "E2_best_n128.json"
    assert row["ratio_starts"] <= min(row["held"], sum(t is not None for t in reference))
    assert 0.8 < row["ratio_median"] < 1.6 and row["ratio_p90"] >= row["ratio_median"]


def test_configuration_rows_are_mean_min_and_max_over_seeds_and_group_by_recipe():
    def row(overrides, seed, within, ratio):
        return {"row": "trial", "configuration": " ".join(["E1", overrides]).strip(), "recipe": "E1",
                "overrides": overrides, "seed": seed, "target": "E1", "n": 128, "within": within, "held": 128,
                "time_median": 26.0, "ratio_median": ratio, "ratio_p90": None, "train_wall_s": 60.0 * seed, "run": str(seed),
                "within_lo": 0.0, "within_hi": 0.2, "commit": "abc"}

    trials = [row("", 0, 10, 1.2), row("", 1, 8, 1.4), row("buffer.reflect=0.5", 2, 12, None)]
    by_config = report.tables(trials)["configurations"]
    assert [c["configuration"] for c in by_config] == ["E1", "E1 buffer.reflect=0.5"]
    plain = by_config[0]
    assert (plain["within_mean"], plain["within_min"], plain["within_max"], plain["seeds"]) == (9, 8, 10, "0 1")
    assert plain["ratio_median_mean"] == pytest.approx(1.3) and plain["ratio_p90_mean"] is None
    by_recipe, = report.tables(trials, by="recipe")["configurations"]
    assert by_recipe["trials"] == 3 and by_recipe["overrides"] == "(several)" and by_recipe["within_max"] == 12
    assert by_recipe["ratio_median_min"] == 1.2 and by_recipe["train_wall_s_max"] == 120.0
    with pytest.raises(report.ReportError, match="by='seed'"):
        report.tables(trials, by="seed")
    text = report.markdown(report.tables(trials, by="recipe"), "ks-torchrl report x by=recipe")
    assert "| recipe | seeds |" in text and "9.0" not in text and "10.0 (8.0-12.0)" in text
