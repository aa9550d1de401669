"""Training runs and their tables: ``train``, ``recipe``, ``convert``, ``sweep``, ``report``."""
from dataclasses import MISSING, dataclass

from .evaluate import eval_text
from .options import Call, Command, log, option

#: Exit status of a run stopped by a dead collector worker: EX_TEMPFAIL of sysexits.h, "try again"
#: (a scheduler may requeue it: ``resume=`` completes the run).
EXIT_WORKER_LOST = 75


def _recipe_option():
    """The ``recipe=`` key of ``train`` and ``recipe`` (a field each)."""
    return option("E2", "the recipe: a name of ks_torchrl/recipes (E1, E2, E3, smoke, ...) or a .yaml file",
                  metavar="name")


@dataclass
class Train(Command):
    """training by a recipe's stages, then its evaluation

    The recipe's settings with the same overrides: `ks-torchrl recipe <name> [key=value ...]`.
    """

    name = "train"
    rest = "key=value overrides of the recipe; resume=<run dir> continues a stopped run"
    recipe: str = _recipe_option()

    def run(self, call: Call) -> int:
        from ..pipeline.checkpoint import CheckpointError
        from ..pipeline.config import RecipeError
        from ..pipeline.faults import Interrupted, RunFolderBusy, WorkerLost
        from ..pipeline.train import train

        try:
            result = train(self.recipe, call.rest, log=log)
        except (RecipeError, CheckpointError, RunFolderBusy, FloatingPointError) as err:
            return call.fail(err)
        except Interrupted as err:   # pre-empted (SIGTERM) or Ctrl-C: checkpoint written, 128 + signal
            call.fail(err)
            return err.exit_code
        except WorkerLost as err:
            call.fail(err)
            return EXIT_WORKER_LOST
        return call.done(result, eval_text(result))


@dataclass
class Recipe(Command):
    """the resolved recipe that `ks-torchrl train` uses for the same words (YAML; JSON with --json)"""

    name = "recipe"
    rest = "key=value overrides of the recipe, as `ks-torchrl train` takes them"
    leading = ("recipe",)   # ks-torchrl recipe E3 ...
    recipe: str = _recipe_option()

    def run(self, call: Call) -> int:
        from omegaconf import OmegaConf

        from ..pipeline.config import RecipeError, load_config

        try:
            if any(item.startswith("resume=") for item in call.rest):
                raise RecipeError("resume=: a resumed run keeps the recipe it was started with (config.yaml in "
                                  "its run folder)")
            cfg = load_config(self.recipe, call.rest)
        except RecipeError as err:
            return call.fail(err)
        if call.json:
            return call.done(OmegaConf.to_container(cfg, resolve=True))
        print(OmegaConf.to_yaml(cfg), end="")
        return 0


@dataclass
class Convert(Command):
    """training checkpoints written before ks_torchrl stored only plain types, rewritten so that they resume

    Read without running code; the original is kept as <file>.before-convert.
    """

    name = "convert"
    flags = True
    paths: list = option(MISSING, "checkpoint files (checkpoints/<stage>.pt of a run folder)", nargs="+")

    def run(self, call: Call) -> int:
        from ..pipeline.checkpoint import CheckpointError, convert_checkpoint

        results = []
        for path in self.paths:
            try:
                results.append(convert_checkpoint(path))
            except CheckpointError as err:
                return call.fail(err)
        text = "\n".join(f"{r['path']}: converted (the original kept as {r['kept']})" if r["converted"]
                         else f"{r['path']}: holds only plain types already, left as it is" for r in results)
        return call.done(results, text)


@dataclass
class Sweep(Command):
    """a grid of trainings as Ray Tune trials

    Each trial is a `ks-torchrl train` run in <run_dir>/<name>/trials/<trial>; the tables go to
    results.csv, .json, .md. One line per finished trial on stderr, the tables at the end; 143
    after a SIGTERM (with the resume command).
    """

    name = "sweep"
    rest = ("the keys of ks_torchrl.analysis.sweep.parse: recipe=E1,E3 seeds=0,1,2 [key=v1,v2 ...] [threads=1] "
            "[max_concurrent=<cores/threads>] [max_failures=2] [address=auto] [name=sweep] [run_dir=runs] | "
            "resume=<sweep dir>")

    def run(self, call: Call) -> int:
        from ..pipeline.config import RecipeError

        try:
            from ..analysis import sweep
        except ImportError as err:
            return call.fail(f"needs Ray Tune ({err}); pip install 'ks_torchrl[ray]'")
        try:
            spec, resume = sweep.parse(call.rest)
            result = sweep.run_sweep(spec, resume=resume, log=log)
        except (sweep.SweepError, RecipeError) as err:
            return call.fail(err)
        if "resume" in result:
            call.fail(f"stopped by SIGTERM, {len(result['stopped'])} running trial(s) checkpointed; "
                      f"resume with: {result['resume']}")
            return sweep.EXIT_STOPPED
        call.done(result, sweep.summary(result))
        return 1 if result["failed"] else 0


@dataclass
class Report(Command):
    """seed tables (per run and per configuration: mean, min-max over seeds) from finished run
    folders, sweep folders or policy files"""

    name = "report"
    rest = "the run folders, sweep folders and policy files, in the order of the tables"
    by: str = option("configuration", "the rows of the seed table: configuration, recipe or target")
    out: str | None = option(None, "a folder for results.csv, .json, .md and within20.png (default: none)",
                             metavar="dir")

    def run(self, call: Call) -> int:
        from ..analysis import report
        from ..pipeline.checkpoint import CheckpointError

        if not call.rest:
            return call.fail("name at least one run folder, sweep folder or policy")
        try:
            by = report.check_grouping(self.by)   # before any evaluation
            rows = report.collect(call.rest, log=log)
        except (report.ReportError, CheckpointError, ValueError) as err:
            return call.fail(err)
        result = report.tables(rows, by=by)
        command = call.line(with_json=False)
        if self.out is not None:
            result["files"] = report.write_results(self.out, result, command)
        return call.done(result, report.markdown(result, command))
