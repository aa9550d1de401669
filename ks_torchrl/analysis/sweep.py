"""Seed studies by one command, on Ray Tune: ``ks-torchrl sweep recipe=E1,E3 seeds=0,1,2 buffer.reflect=0,0.5``.

The grid (recipes x override values x seeds) runs as Ray Tune trials of one :class:`ray.tune.Tuner`.
Each trial is a normal ``ks-torchrl train`` run, started as a subprocess by the trial's Ray worker,
in a run folder of its own, ``<sweep>/trials/<trial>``: ``evaluate``, ``resume=``, the figures and
``ks-torchrl report`` work on it unchanged, and the run keeps its own signal handling, lock and
checkpoints (a Ray worker runs a function trainable in a thread, where no signal handler can be
installed). The sweep's folder, ``<run_dir>/<name>`` (``sweep``, ``sweep-2``, ...), holds:

* ``sweep.json``: the grid, the command and the commit;
* ``trials/<trial>/``: the run folders, with ``trials/<trial>.log`` the output of each training;
* ``tune/``: Tune's experiment state (``Tuner.restore`` reads it);
* ``results.csv``, ``results.json``, ``results.md``, ``within20.png``: the tables of
  :mod:`ks_torchrl.analysis.report`, the same as ``ks-torchrl report <sweep>`` gives.

Fault tolerance is Tune's, with the run's own checkpoints:

* a trial whose training dies (killed, a lost worker) fails, and Tune retries it
  (``FailureConfig(max_failures)``); the retry finds the run folder's checkpoint and runs
  ``train resume=``, so the trial ends with the counters of an uninterrupted run;
* SIGTERM of the sweep: each running training gets SIGTERM, writes its checkpoint and exits;
  Tune stops and saves its state; the sweep prints ``ks-torchrl sweep resume=<sweep>`` on one line
  and exits with 143;
* ``ks-torchrl sweep resume=<sweep>`` (``Tuner.restore``, unfinished and errored trials again)
  runs only the trials without an evaluation; each resumes from its checkpoint;
* a training also ends (with its checkpoint) when its Ray worker is killed: it gets SIGTERM
  when the thread that started it ends (:func:`~ks_torchrl.pipeline.faults.die_with_parent`).

Each trial asks Tune for ``threads`` CPUs (1 unless set) and passes ``threads=`` to ``train``.
The number of trials at once is the cluster's CPUs over ``threads`` (``max_concurrent=`` sets it).
``address=auto`` joins a running cluster (``ray start --head`` on one node, ``ray start
--address=...`` on the others); the sweep's folder must then be on storage that every node sees.
"""
from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import os
import re
import signal
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import ray
from ray import tune

from ..pipeline.checkpoint import git_commit
from ..pipeline.config import RecipeError, load_config
from ..pipeline.faults import lock_holder
from ..pipeline.run import free_path
from ..pipeline.trial import STOPPING, finished, run_trial
from .report import markdown, run_folder_row, tables, write_results

#: Keys of the sweep itself; every other ``key=v1,v2`` is an override of the recipe swept over.
SWEEP_KEYS = ("recipe", "seeds", "max_concurrent", "address", "name", "run_dir", "threads", "max_failures", "resume")
#: Exit status of a sweep stopped by SIGTERM (128 + 15, as ``train``'s).
EXIT_STOPPED = 128 + signal.SIGTERM


class SweepError(ValueError):
    """A sweep argument that does not fit (the message names it)."""


@dataclass
class SweepSpec:
    """The grid and how to run it (the arguments of ``ks-torchrl sweep``)."""

    recipes: list = field(default_factory=lambda: ["E2"])
    seeds: list = field(default_factory=lambda: [0])
    grid: dict = field(default_factory=dict)          # override key -> values
    threads: int = 1
    max_concurrent: int = 0                           # 0: cluster CPUs // threads
    max_failures: int = 2
    address: str = ""                                 # "" starts a local Ray; "auto" joins a cluster
    name: str = "sweep"
    run_dir: str = "runs"

    def trials(self) -> list[dict]:
        """Every trial of the grid: ``{"trial", "recipe", "overrides", "seed"}``, seeds innermost."""
        keys = list(self.grid)
        out = []
        for recipe in self.recipes:
            for values in itertools.product(*(self.grid[k] for k in keys)):
                overrides = [f"{k}={v}" for k, v in zip(keys, values)]
                for seed in self.seeds:
                    out.append({"trial": trial_name(recipe, overrides, seed), "recipe": recipe,
                                "overrides": overrides, "seed": int(seed)})
        return out


def split_values(text: str) -> list[str]:
    """``0,0.5`` -> ``["0", "0.5"]``; commas inside brackets stay (``[64,64],[128,64]``)."""
    out, depth, current = [], 0, ""
    for ch in text:
        if ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(current)
            current = ""
        else:
            current += ch
    out.append(current)
    if any(not v.strip() for v in out):
        raise SweepError(f"empty value in {text!r}")
    return [v.strip() for v in out]


def trial_name(recipe: str, overrides, seed: int) -> str:
    """A trial's folder name: ``E1_buffer.reflect=0.5_seed0``. Where characters a path cannot hold
    were replaced, or the name is long, or the recipe is a file, a short hash of the whole
    trial keeps names of different trials apart."""
    raw = "_".join([recipe, *overrides, f"seed{seed}"])
    name = re.sub(r"[^A-Za-z0-9_.=+-]", "-", "_".join([Path(recipe).stem, *overrides, f"seed{seed}"]))
    if name != raw or len(name) > 150:
        digest = hashlib.sha1(raw.encode()).hexdigest()[:8]
        name = f"{name[:140]}_{digest}"
    return name


def parse(items) -> tuple[SweepSpec, str]:
    """``(spec, resume folder)`` of the command line's ``key=value`` items."""
    spec, resume, keys = SweepSpec(), "", []
    for item in items:
        key, sep, value = item.partition("=")
        if key in keys:
            raise SweepError(f"{key}= is given twice")
        keys.append(key)
        if not sep or not key:
            raise SweepError(f"argument {item!r} is not of the form key=value")
        if not value:
            raise SweepError(f"argument {item!r} has no value")
        if key == "recipe":   # a recipe file is named by its absolute path: the trainings run elsewhere
            spec.recipes = [str(Path(r).resolve()) if Path(r).suffix in (".yaml", ".yml") and Path(r).is_file() else r
                            for r in split_values(value)]
        elif key == "seeds":
            try:
                spec.seeds = [int(v) for v in split_values(value)]
            except ValueError:
                raise SweepError(f"seeds={value!r}: seeds are integers, e.g. seeds=0,1,2") from None
        elif key in ("threads", "max_concurrent", "max_failures"):
            try:
                number = int(value)
            except ValueError:
                raise SweepError(f"{key}={value!r} is not an integer") from None
            if number < (1 if key == "threads" else 0):
                raise SweepError(f"{key}={value!r} is out of range")
            setattr(spec, key, number)
        elif key in ("address", "name", "run_dir"):
            setattr(spec, key, value)
        elif key == "resume":
            resume = value
        elif key in ("seed", "overrides"):
            raise SweepError(f"{key}= is set by the sweep for each trial")
        else:
            spec.grid[key] = split_values(value)
    fixed = [k for k in keys if k not in ("resume", "address")]
    if resume and fixed:
        raise SweepError(f"resume= continues the sweep as it was started ({', '.join(fixed)}= cannot change); "
                         "only address= may be given with it")
    for what, values in [("recipe", spec.recipes), ("seeds", [str(v) for v in spec.seeds]), *spec.grid.items()]:
        if len(set(values)) != len(values):
            raise SweepError(f"{what}={','.join(values)} repeats a value")
    if "/" in spec.name or spec.name in ("", ".", ".."):
        raise SweepError(f"name={spec.name!r} is not a folder name")
    return spec, resume


def check(spec: SweepSpec) -> list[dict]:
    """Every trial's recipe built and validated before anything runs: a wrong key or value fails
    here, in one line naming it."""
    trials = spec.trials()
    names = [t["trial"] for t in trials]
    if len(set(names)) != len(names):
        raise SweepError(f"two trials would share a run folder: {sorted(n for n in set(names) if names.count(n) > 1)[0]}")
    for t in trials:
        try:
            load_config(t["recipe"], [*t["overrides"], f"seed={t['seed']}", f"threads={spec.threads}"])
        except RecipeError as err:
            raise RecipeError(f"trial {t['trial']}: {err}") from None
    return trials


def new_folder(spec: SweepSpec) -> Path:
    path = free_path(Path(spec.run_dir), spec.name)
    (path / "trials").mkdir(parents=True)
    return path.resolve()


def _trial_dirname(trial) -> str:
    return trial.config["trial"]["trial"]


class TrialLines(tune.Callback):
    """One line per finished trial, with its figures (its row, read here from its run folder), and
    one per failed attempt."""

    def __init__(self, log, folder):
        self.log, self.folder = log, Path(folder)

    def on_trial_complete(self, iteration, trials, trial, **info):
        try:   # an exception here would end Tune's loop and every running trial with it
            self._line(trial)
        except Exception as err:
            self.log(f"trial {trial.config['trial']['trial']} finished; its row could not be read ({err})")

    def _line(self, trial):
        run = self.folder / "trials" / trial.config["trial"]["trial"]
        if not (run / "eval.json").is_file():
            return
        r = run_folder_row(run)
        ratio = "" if r.get("ratio_median") is None else f", time ratio {r['ratio_median']:.2f} (p90 {r['ratio_p90']:.2f})"
        wall = r.get("train_wall_s")
        self.log(f"trial {r.get('configuration', '')} seed {r.get('seed')}: {r['within']}/{r['n']} within 20 "
                 f"[{100 * r['within_lo']:.0f}, {100 * r['within_hi']:.0f} %], held {r['held']}/{r['n']}, median time "
                 f"{'-' if r.get('time_median') is None else format(r['time_median'], '.2f')}{ratio}"
                 + ("" if wall is None else f", trained in {wall / 60:.1f} min" if wall >= 60 else f", trained in {wall:.0f} s"))

    def on_trial_recover(self, iteration, trials, trial, **info):
        self.log(f"trial {trial.config['trial']['trial']} failed (attempt {trial.num_failures}); Tune retries it, "
                 f"and it resumes from its checkpoint")

    def on_trial_error(self, iteration, trials, trial, **info):
        self.log(f"trial {trial.config['trial']['trial']} failed (attempt {trial.num_failures}), no attempt left "
                 f"(max_failures); its log: trials/{trial.config['trial']['trial']}.log")


class SweepStop(tune.Callback):
    """SIGTERM of the sweep, in two steps.

    The signal handler marks the sweep as stopping (no trial starts a training any more) and
    sends SIGTERM to each running training of this host; each writes its checkpoint at its next
    safe point and exits with 143. At Tune's next step (in its loop, on the main thread) the
    callback waits until they have ended, then starts Tune's own graceful stop (its SIGUSR1
    handler, installed by Tune once its loop runs): the experiment state is saved and the
    workers end. Waiting first matters: Ray ends a worker's children when the worker ends.
    """

    def __init__(self, folder: Path, trials: list[dict]):
        self.folder, self.trials = Path(folder), trials
        self.signum, self.sent, self.tune_stopped, self._previous = None, {}, False, None

    def running(self) -> dict:
        out = {}
        for t in self.trials:
            pid = lock_holder(self.folder / "trials" / t["trial"])
            if pid is not None:
                out[t["trial"]] = pid
        return out

    def _forward(self) -> None:
        for trial, pid in self.running().items():
            if self.sent.get(trial) == pid:
                continue
            try:
                os.kill(pid, signal.SIGTERM)
                self.sent[trial] = pid
            except OSError:
                pass

    def _handler(self, signum, frame):
        if self.signum is not None:
            return
        self.signum = signum
        (self.folder / STOPPING).write_text(f"SIGTERM at {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
        self._forward()

    def on_step_begin(self, iteration, trials, **info):
        if self.signum is None or self.tune_stopped:
            return
        self.wait()
        self.tune_stopped = True
        os.kill(os.getpid(), signal.SIGUSR1)

    def wait(self, timeout_s: float = 300.0) -> None:
        """Until no training of the sweep runs any more on this host (a training started meanwhile
        gets its SIGTERM too)."""
        end = time.monotonic() + timeout_s
        while self.running() and time.monotonic() < end:
            self._forward()
            time.sleep(0.2)

    def checkpointed(self) -> list[str]:
        """The trials whose training a SIGTERM stopped with its checkpoint (their logs say so)."""
        out = []
        for trial in sorted(self.sent):
            log = self.folder / "trials" / f"{trial}.log"
            if log.is_file() and "stopped by SIGTERM" in log.read_text(errors="replace").rsplit("\n# ", 1)[-1]:
                out.append(trial)
        return out

    def __enter__(self):
        self._previous = signal.signal(signal.SIGTERM, self._handler)
        return self

    def __exit__(self, *exc):
        signal.signal(signal.SIGTERM, self._previous)


def _ray_init(address: str, log) -> None:
    if ray.is_initialized():
        return
    kwargs = {"include_dashboard": False, "log_to_driver": False, "logging_level": "WARNING",
              "configure_logging": True}
    if address:
        ray.init(address=address, **kwargs)
    else:
        # a Ray of its own (not one that RAY_ADDRESS or a running `ray start` names), on the CPUs this
        # process may use; its raylet does not SIGKILL a dead worker's children, so that a training
        # gets its SIGTERM (faults.die_with_parent) and checkpoints
        os.environ.setdefault("RAY_kill_child_processes_on_worker_exit", "0")
        os.environ.setdefault("RAY_process_group_cleanup_enabled", "0")
        # Ray runs its workers at nice 15 unless told; the trials are the work here, and at 15 they wait
        # behind every other process of the machine (on 2 busy cores, minutes for a trial to start)
        os.environ.setdefault("RAY_worker_niceness", "0")
        ray.init(address="local", num_cpus=len(os.sched_getaffinity(0)), **kwargs)
    log(f"Ray: {int(ray.cluster_resources().get('CPU', 0))} CPUs on {len(ray.nodes())} node(s)")


def _concurrency(spec: SweepSpec) -> int:
    if spec.max_concurrent:
        return spec.max_concurrent
    return max(1, int(ray.cluster_resources().get("CPU", 1)) // spec.threads)


def run_sweep(spec: SweepSpec | None = None, resume: str = "", log=print) -> dict:
    """Run (or with ``resume=<sweep folder>`` continue) a sweep; the tables of its finished trials,
    written into its folder. ``result["stopped"]`` lists the trials a SIGTERM checkpointed."""
    if resume:
        folder = Path(resume).resolve()
        meta_file = folder / "sweep.json"
        if not meta_file.is_file():
            raise SweepError(f"resume={resume}: no sweep.json there, so it is not a sweep folder")
        meta = json.loads(meta_file.read_text())
        address = (spec or SweepSpec()).address
        spec = SweepSpec(**meta["spec"])
        spec.address = address or spec.address
        trials, cwd = meta["trials"], meta.get("cwd", os.getcwd())
        (folder / STOPPING).unlink(missing_ok=True)
    else:
        trials = check(spec)
        folder, cwd = new_folder(spec), os.getcwd()
        command = "ks-torchrl sweep " + " ".join(
            [f"recipe={','.join(spec.recipes)}", f"seeds={','.join(map(str, spec.seeds))}",
             *(f"{k}={','.join(v)}" for k, v in spec.grid.items())])
        meta = {"spec": asdict(spec), "trials": trials, "command": command, "commit": git_commit(),
                "folder": str(folder), "cwd": cwd}
        (folder / "sweep.json").write_text(json.dumps(meta, indent=1))
    unfinished = [t for t in trials if not finished(folder / "trials" / t["trial"])]
    log(f"sweep {folder}: {len(trials)} trials, {len(unfinished)} to run")
    _ray_init(spec.address, log)
    concurrent = _concurrency(spec)
    trainable = tune.with_resources(run_trial, {"cpu": spec.threads})
    terminal = sys.stdout.isatty()
    if not terminal:   # Tune's tables and boxes only in a terminal: stdout is then the command's own
        os.environ["RAY_AIR_NEW_OUTPUT"] = "0"
    with SweepStop(folder, trials) as stop:
        if unfinished:
            tune_path = folder / "tune"
            # Tune's state restores where it is complete and the folder has not moved (its trials hold
            # the folder's path); otherwise a new experiment over the unfinished trials, which resume
            # from their run folders all the same
            if resume and any(tune_path.glob("experiment_state-*.json")) and meta.get("folder") == str(folder):
                tuner = tune.Tuner.restore(str(tune_path), trainable, resume_unfinished=True, resume_errored=False,
                                           restart_errored=True)
                tuner._local_tuner._run_config.callbacks = [TrialLines(log, folder), stop]
            else:
                run_config = tune.RunConfig(name=free_path(folder, "tune").name, storage_path=str(folder),
                                            verbose=1 if terminal else 0,
                                            failure_config=tune.FailureConfig(max_failures=spec.max_failures),
                                            callbacks=[TrialLines(log, folder), stop])
                param_space = {"trial": tune.grid_search(unfinished), "sweep": str(folder), "threads": spec.threads,
                               "cwd": cwd}
                tuner = tune.Tuner(trainable, param_space=param_space, run_config=run_config,
                                   tune_config=tune.TuneConfig(max_concurrent_trials=concurrent, reuse_actors=True,
                                                               trial_dirname_creator=_trial_dirname))
            log(f"{min(concurrent, len(unfinished))} trials at once, {spec.threads} thread(s) each")
            with contextlib.nullcontext() if terminal else contextlib.redirect_stdout(sys.stderr):
                tuner.fit()
        if stop.signum is not None:
            stop.wait()
    result = report_sweep(folder)
    result["failed"] = [t["trial"] for t in trials if not finished(folder / "trials" / t["trial"])]
    result["stopped"] = stop.checkpointed()
    if stop.signum is not None and result["failed"]:
        result["resume"] = f"ks-torchrl sweep resume={folder}"
    return result


def report_sweep(folder) -> dict:
    """The tables of a sweep's finished trials (:mod:`~ks_torchrl.analysis.report`), written as
    ``results.*`` in its folder."""
    folder = Path(folder)
    meta = json.loads((folder / "sweep.json").read_text())
    rows = []
    for t in meta["trials"]:
        run = folder / "trials" / t["trial"]
        if (run / "eval.json").is_file():
            try:
                rows.append(run_folder_row(run))
            except Exception as err:   # one unreadable folder does not lose the others' tables
                print(f"{run}: left out of the tables ({type(err).__name__}: {err})", file=sys.stderr)
    result = tables(rows)
    result["sweep"] = str(folder)
    result["files"] = write_results(folder, result, f"ks-torchrl report {folder}")
    return result


def summary(result: dict) -> str:
    """What the command prints at the end: the configuration and trial tables."""
    done = len(result["trials"])
    text = markdown(result)
    if result.get("failed"):
        text += f"\nnot finished: {', '.join(result['failed'])}\n"
    return text + f"\n{done} trials finished; tables in {result['files']['md']}\n"


__all__ = ["EXIT_STOPPED", "SweepError", "SweepSpec", "check", "parse", "report_sweep", "run_sweep", "split_values",
           "summary", "trial_name"]
