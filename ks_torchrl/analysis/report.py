"""Seed tables from finished runs: ``ks-torchrl report <run dir | sweep dir | policy> ... [--json]``.

One row per run (a *trial*): its recipe, its overrides, its seed, the successes within
``eval.success_within`` (20 time units) with their 95 % Wilson interval, the starts reached and
held, the median time, the per-start time ratio against the full-knowledge reference
``<T>_best_n128.json`` (``docs/optimal/``, shipped as ``ks_torchrl/data/optimal/``) where the
target has one and the evaluation ran on its starts, the same figures of its teacher where it has
a teacher stage, the training wall time with where it went (:func:`wall_parts`) and the commit.
Then one row per *configuration* (recipe and overrides, the seed left out): the mean and the
minimum and maximum over its seeds, as the project reports every claim about a recipe.

What a row reads:

* a run folder: ``eval.json`` (the evaluation ``train`` ends with) and ``config.yaml``; the
  commit from ``eval.json`` or, for folders written before it held one, from ``policy.pt``;
* a sweep folder (``ks-torchrl sweep``): every run folder under its ``trials/``;
* any other folder: every run folder below it;
* a policy file or a shipped policy's name (``seeds/E1_0``): evaluated here on the recipe's
  evaluation starts (it has no ``eval.json``); no wall time.

A run's overrides are those ``train`` recorded (``overrides`` in ``config.yaml``). A folder
written before they were recorded gets as recipe its name if that is a recipe, else its
target's, and as overrides the keys where its ``config.yaml`` differs from that recipe as it is
now. Neither the seed nor where the run was written (``run_dir``, ``name``, ``resume``,
``threads``, ``logger.*``) is part of a configuration. ``by="recipe"`` (or ``"target"``) groups
the rows by recipe (target) alone, whatever their overrides: the seeds of a recipe made in
different ways, as the shipped seed policies were, then share one row.

Written here because the project's run folder is its own format: TorchRL's loggers and Ray
Tune's ``ResultGrid`` hold scalars, not the per-start evaluation that the ratio needs.
"""
from __future__ import annotations

import csv
import functools
import io
import json
import math
from importlib import resources
from pathlib import Path

from omegaconf import OmegaConf

from ..envs.systems import get_system
from ..pipeline.checkpoint import POLICY_FORMAT, CheckpointError, load_checked
from ..pipeline.config import RecipeError, available_recipes, load_config, saved_config
from ..pipeline.evaluate import evaluate_policy, load_policy, shipped_policy, wilson_interval
from .optimal import against_reference

#: Keys that say where or how fast a run ran, not what it learned: left out of a configuration.
NOT_CONFIGURATION = ("seed", "run_dir", "name", "resume", "threads", "logger.")

#: Columns of a trial row, in the order of ``results.csv`` and of the Markdown table.
TRIAL_FIELDS = ("row", "configuration", "recipe", "overrides", "seed", "target", "n", "within", "within_lo",
                "within_hi", "held", "time_median", "ratio_median", "ratio_p90", "ratio_starts", "reference",
                "dissipation_ratio", "actuation_power",
                "teacher_within", "teacher_held", "teacher_ratio_median", "teacher_ratio_p90", "train_wall_s",
                "wall_parts", "commit", "run")
#: Columns of a configuration row: the figures of its trials, mean with minimum and maximum.
SUMMARISED = ("within", "held", "time_median", "ratio_median", "ratio_p90", "teacher_within", "teacher_ratio_median",
              "train_wall_s")
CONFIGURATION_FIELDS = ("row", "configuration", "recipe", "overrides", "target", "n", "seeds", "trials",
                        *(f"{k}_{s}" for k in SUMMARISED for s in ("mean", "min", "max")))


class ReportError(ValueError):
    """A path that is neither a run folder, a folder of runs nor a policy."""


def reference_file(target: str) -> Path | None:
    """``<target>_best_n128.json``, the per-start best full-knowledge reference, or ``None``."""
    path = Path(str(resources.files("ks_torchrl") / "data" / "optimal" / f"{target}_best_n128.json"))
    return path if path.is_file() else None


@functools.lru_cache(maxsize=None)
def _reference(target: str) -> dict | None:
    """The parsed reference of ``target``, read once for all the rows of a report."""
    path = reference_file(target)
    return json.loads(path.read_text()) if path is not None else None


def _configuration_overrides(cfg) -> list[str]:
    """The overrides that make a run's configuration: recorded by ``train``, else the differences
    from its recipe as it is now."""
    recorded = list(cfg.get("overrides") or [])
    if recorded or cfg.get("recipe"):
        items = recorded
    else:
        items = _difference(cfg)
    return sorted(i for i in items if not i.partition("=")[0].startswith(NOT_CONFIGURATION))


def _old_recipe(cfg) -> str | None:
    """The recipe of a run that did not record it: its name if that is a recipe, else its target's."""
    known = available_recipes()
    return next((r for r in (cfg.name, cfg.env.target) if r in known), None)


def _difference(cfg) -> list[str]:
    recipe = _old_recipe(cfg)
    if recipe is None:
        return []
    try:
        now = OmegaConf.to_container(load_config(recipe), resolve=True)
    except RecipeError:
        return []
    then = OmegaConf.to_container(cfg, resolve=True)
    out = []

    def walk(a, b, prefix):
        for key in sorted(set(a) | set(b)):
            x, y = a.get(key), b.get(key)
            if isinstance(x, dict) and isinstance(y, dict):
                walk(x, y, f"{prefix}{key}.")
            elif x != y and key not in ("recipe", "overrides", "base"):
                out.append(f"{prefix}{key}={json.dumps(y) if isinstance(y, (list, dict)) else y}")

    walk(now, then, "")
    return out


def _recipe_name(cfg) -> str:
    return str(cfg.get("recipe") or _old_recipe(cfg) or cfg.name)


def configuration_name(recipe: str, overrides) -> str:
    """``E1`` or ``E1 buffer.reflect=0.5``: a configuration, the key of its rows."""
    return " ".join([recipe, *overrides])


def wall_parts(result: dict) -> str:
    """Where a run's training time went, in seconds, from its ``eval.json``: each stage, the
    teacher's stages within the teacher stage, and a distillation's rounds split into collection
    (the labels included), regression and validation, e.g. ``teacher 700 (ddpg 480, apg 203),
    distill 742 (collect 40, regression 600, validation 100), apg 379``."""
    parts = []
    for name, stage in (result.get("stages") or {}).items():
        text, inner = f"{name} {stage.get('wall_s', 0):.0f}", []
        if name == "teacher":
            inner = [f"{n} {s.get('wall_s', 0):.0f}" for n, s in (stage.get("stages") or {}).items()]
        rounds = (result.get("distill_rounds") or []) if name == "distill" else []
        if rounds and "fit_s" in rounds[0]:
            inner = [f"{what} {sum(r.get(key, 0) for r in rounds):.0f}"
                     for what, key in (("collect", "collect_s"), ("regression", "fit_s"), ("validation", "validate_s"))]
        parts.append(text + (f" ({', '.join(inner)})" if inner else ""))
    return ", ".join(parts)


def reference_name(cfg, target: str) -> str:
    """Whose ``<name>_best_n128.json`` a run is compared with: the target's (KS: E1, E2, E3), or on
    a flow in a box, where one target (the laminar state) has a reference per plant, the recipe's (K40, K40_easy)."""
    return _recipe_name(cfg) if get_system(cfg.env.system).plane else target


def _ratios(result: dict, target: str, cfg) -> dict | None:
    """The per-start time ratio of an evaluation against its reference, where it ran on its starts."""
    plane = get_system(cfg.env.system).plane
    reference = _reference(reference_name(cfg, target)) if cfg.env.system == "ks" or plane else None
    if reference is None or not math.isclose(float(cfg.eval.success_distance), 0.1):
        return None
    try:   # the same starts (number, bank, target) as the reference, or no ratio
        return against_reference({**result, "target": target}, reference)
    except ValueError:
        return None


def trial_row(cfg, result: dict, run: str, commit: str = "") -> dict:
    """One trial's row from its recipe ``cfg`` and its evaluation ``result`` (``eval.json``); a run
    with a teacher stage has its teacher's figures beside its own (``teacher_*``)."""
    overrides = _configuration_overrides(cfg)
    recipe = _recipe_name(cfg)
    lo, hi = wilson_interval(result["successes"], result["n"])
    row = {"row": "trial", "configuration": configuration_name(recipe, overrides), "recipe": recipe,
           "overrides": " ".join(overrides), "seed": int(cfg.seed), "target": result.get("target", cfg.env.target),
           "n": result["n"], "within": result["successes"], "within_lo": lo, "within_hi": hi,
           "held": result["reached"], "time_median": result.get("time_median"),
           "ratio_median": None, "ratio_p90": None, "ratio_starts": None, "reference": "",
           "teacher_within": None, "teacher_held": None, "teacher_ratio_median": None, "teacher_ratio_p90": None,
           "train_wall_s": result.get("train_wall_s"), "wall_parts": wall_parts(result), "commit": commit, "run": run}
    ratios = _ratios(result, row["target"], cfg)
    if ratios is not None:
        row.update(ratio_median=ratios["ratio_median"], ratio_p90=ratios["ratio_p90"],
                   ratio_starts=ratios["both_reached"], reference=f"{reference_name(cfg, row['target'])}_best_n128.json")
    for key in ("dissipation_ratio", "actuation_power"):   # a flow in a box's figures (evaluate_policy)
        row[key] = result.get(key)
    teacher = result.get("teacher")
    if isinstance(teacher, dict) and "successes" in teacher:   # the teacher stage's eval.json
        row.update(teacher_within=teacher["successes"], teacher_held=teacher["reached"])
        ratios = _ratios(teacher, row["target"], cfg)
        if ratios is not None:
            row.update(teacher_ratio_median=ratios["ratio_median"], teacher_ratio_p90=ratios["ratio_p90"])
    return row


def run_folder_row(path) -> dict:
    """The row of a finished run folder (its ``eval.json`` and ``config.yaml``)."""
    path = Path(path)
    result_file, config_file = path / "eval.json", path / "config.yaml"
    if not result_file.is_file():
        raise ReportError(f"{path}: no eval.json, so the run has not finished (resume it: ks-torchrl train "
                          f"resume={path})")
    cfg = saved_config(OmegaConf.to_container(OmegaConf.load(config_file)))
    result = json.loads(result_file.read_text())
    commit = result.get("commit", "")
    if not commit and (path / "policy.pt").is_file():
        try:
            commit = str(load_checked(path / "policy.pt", POLICY_FORMAT).get("commit", ""))
        except CheckpointError:
            commit = ""
    return trial_row(cfg, result, str(path), commit)


def policy_row(name: str) -> dict:
    """The row of a policy file or shipped policy, evaluated here on its recipe's evaluation starts."""
    path = Path(name) if Path(name).exists() else shipped_policy(name)
    cfg, actor, _ = load_policy(path)
    commit = str(load_checked(path, POLICY_FORMAT).get("commit", ""))
    return trial_row(cfg, evaluate_policy(cfg, actor), str(name), commit)


def run_folders(path) -> list[Path]:
    """The run folders a path names: itself, a sweep's ``trials/``, or every one below it."""
    path = Path(path)
    if (path / "config.yaml").is_file():
        return [path]
    below = sorted(p.parent for p in path.rglob("config.yaml") if (p.parent / "eval.json").is_file()
                   or (p.parent / "checkpoints").is_dir())
    # a teacher stage's folder (<run>/teacher) is part of its run's row, not a run of its own
    return [p for p in below if not (p.name == "teacher" and (p.parent / "config.yaml").is_file())]


def collect(paths, log=None) -> list[dict]:
    """The trial rows of ``paths`` (run folders, folders of runs, policies), in the order given."""
    rows = []
    for item in paths:
        path = Path(item)
        if path.is_dir():
            folders = run_folders(path)
            if not folders:
                raise ReportError(f"{path}: no run folder (config.yaml) in it or below it")
            for folder in folders:
                if not (folder / "eval.json").is_file():
                    if log:
                        log(f"{folder}: not finished (no eval.json), left out")
                    continue
                rows.append(run_folder_row(folder))
        elif path.suffix == ".pt" and path.is_file() or shipped_policy(str(item)) is not None:
            rows.append(policy_row(str(item)))
        else:
            raise ReportError(f"{item!r} is neither a run folder, a folder of runs, nor a policy file")
    return rows


def _stats(values):
    values = [v for v in values if v is not None]
    if not values:
        return None, None, None
    return sum(values) / len(values), min(values), max(values)


GROUPINGS = ("configuration", "recipe", "target")


def check_grouping(by: str) -> str:
    if by not in GROUPINGS:
        raise ReportError(f"by={by!r} is not valid; valid values: {', '.join(GROUPINGS)}")
    return by


def configuration_rows(trials: list[dict], by: str = "configuration") -> list[dict]:
    """One row per configuration (or per recipe, or target: ``by``): the mean, minimum and
    maximum of each figure over its trials."""
    check_grouping(by)
    groups: dict[str, list[dict]] = {}
    for row in trials:
        groups.setdefault(row[by], []).append(row)
    out = []
    for name, rows in groups.items():
        first = rows[0]
        same = len({r["overrides"] for r in rows}) == 1
        row = {"row": "configuration", "configuration": name, "recipe": first["recipe"],
               "overrides": first["overrides"] if same else "(several)", "target": first["target"], "n": first["n"],
               "seeds": " ".join(str(r["seed"]) for r in sorted(rows, key=lambda r: r["seed"])), "trials": len(rows)}
        for key in SUMMARISED:
            row[f"{key}_mean"], row[f"{key}_min"], row[f"{key}_max"] = _stats([r.get(key) for r in rows])
        out.append(row)
    return out


def tables(trials: list[dict], by: str = "configuration") -> dict:
    """``{"trials": [...], "configurations": [...]}``, trials sorted by their group and seed."""
    check_grouping(by)
    trials = sorted(trials, key=lambda r: (r[by], r["configuration"], r["seed"], r["run"]))
    return {"trials": trials, "configurations": configuration_rows(trials, by), "by": by}


def _cell(value, fmt: str = "") -> str:
    if value is None or value == "":
        return "-"
    if isinstance(value, float):
        return format(value, fmt or ".2f")
    return str(value)


def markdown(result: dict, command: str = "") -> str:
    """The two tables of ``result`` (:func:`tables`) as Markdown, ready for docs/."""
    lines = []
    if command:
        lines += [f"Regenerate with `{command}`.", ""]
    lines += [f"| {result.get('by', 'configuration')} | seeds | within 20: mean (min-max) | held | median time | time "
              "ratio, median: mean (min-max) | p90 | training min |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for c in result["configurations"]:
        def mmm(key, fmt):
            if c[f"{key}_mean"] is None:
                return "-"
            return f"{c[f'{key}_mean']:{fmt}} ({c[f'{key}_min']:{fmt}}-{c[f'{key}_max']:{fmt}})"
        wall = c["train_wall_s_mean"]
        lines.append(f"| {c['configuration']} | {c['seeds']} | {mmm('within', '.1f')} /{c['n']} | "
                     f"{mmm('held', '.1f')} | {mmm('time_median', '.2f')} | {mmm('ratio_median', '.2f')} | "
                     f"{mmm('ratio_p90', '.2f')} | {_cell(None if wall is None else wall / 60, '.1f')} |")
    lines += ["", "| configuration | seed | within 20 [95 % interval] | held | median time | time ratio: median, p90 "
              "| teacher: within 20, ratio median, p90 | training min | where the time went (s) | commit | run |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for t in result["trials"]:
        wall = t["train_wall_s"]
        ratio = "-" if t["ratio_median"] is None else f"{_cell(t['ratio_median'])}, {_cell(t['ratio_p90'])}"
        teacher = ("-" if t.get("teacher_within") is None else
                   f"{t['teacher_within']}/{t['n']}, {_cell(t['teacher_ratio_median'])}, {_cell(t['teacher_ratio_p90'])}")
        lines.append(f"| {t['configuration']} | {t['seed']} | {t['within']}/{t['n']} [{100 * t['within_lo']:.0f}, "
                     f"{100 * t['within_hi']:.0f} %] | {t['held']}/{t['n']} | {_cell(t['time_median'])} | {ratio} | "
                     f"{teacher} | {_cell(None if wall is None else wall / 60, '.1f')} | {_cell(t.get('wall_parts'))} | "
                     f"{_cell(t['commit'])} | {t['run']} |")
    plane = [t for t in result["trials"] if t.get("dissipation_ratio") is not None]
    if plane:   # a flow in a box: how it dissipates while controlled, and what the actuators put in
        lines += ["", "| configuration | seed | mean D/D_lam while controlled | actuation power | run |",
                  "| --- | --- | --- | --- | --- |"]
        lines += [f"| {t['configuration']} | {t['seed']} | {_cell(t['dissipation_ratio'], '.3f')} | "
                  f"{_cell(t['actuation_power'], '.3g')} | {t['run']} |" for t in plane]
    return "\n".join(lines) + "\n"


def csv_text(result: dict) -> str:
    """``results.csv``: the trial rows, then the configuration rows (column ``row`` says which)."""
    fields = list(dict.fromkeys([*TRIAL_FIELDS, *CONFIGURATION_FIELDS]))
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=fields, restval="")
    writer.writeheader()
    for row in [*result["trials"], *result["configurations"]]:
        writer.writerow({k: ("" if v is None else v) for k, v in row.items()})
    return out.getvalue()


def figure(result: dict, path) -> Path:
    """Within 20 per configuration: each seed a point with its Wilson interval, the mean a bar."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    configs = result["configurations"]
    fig, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(configs) + 2), 3.5))
    by = result.get("by", "configuration")
    for i, c in enumerate(configs):
        rows = [t for t in result["trials"] if t[by] == c["configuration"]]
        for j, t in enumerate(rows):
            x = i + (j - (len(rows) - 1) / 2) * 0.12
            share = 100 * t["within"] / t["n"]
            ax.errorbar(x, share, yerr=[[share - 100 * t["within_lo"]], [100 * t["within_hi"] - share]], fmt="o",
                        color="C0", capsize=3)
        ax.hlines(100 * c["within_mean"] / c["n"], i - 0.3, i + 0.3, color="C1")
    ax.set_xticks(range(len(configs)), [c["configuration"] for c in configs], rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("within 20 time units (%)")
    ax.set_ylim(0, 100)
    ax.set_title("each seed with its 95 % Wilson interval; line: mean over seeds", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_results(folder, result: dict, command: str = "") -> dict:
    """``results.csv``, ``results.json``, ``results.md`` and ``within20.png`` in ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "results.csv").write_text(csv_text(result))
    (folder / "results.json").write_text(json.dumps(result, indent=1))
    (folder / "results.md").write_text(markdown(result, command))
    files = {"csv": folder / "results.csv", "json": folder / "results.json", "md": folder / "results.md"}
    if result["configurations"]:
        files["figure"] = figure(result, folder / "within20.png")
    return {k: str(v) for k, v in files.items()}


__all__ = ["GROUPINGS", "ReportError", "check_grouping", "collect", "configuration_rows", "csv_text", "markdown", "run_folder_row", "tables",
           "trial_row", "write_results"]
