"""Training recipes: YAML files with a shared base, ``key=value`` overrides, merged onto the typed
schema (:mod:`ks_torchrl.pipeline.schema`) and checked *before* anything is built: an unknown key,
a value of the wrong type or an unknown target fails with a message naming it.
``recipes/<name>.yaml`` may name a parent with ``base: <name>``; the parent is merged first.

A recipe lists its training stages (``stages: [ddpg, apg]``). The flags that chose them before
(``loss.algorithm=apg|shac|distill``, ``apg.finetune``, ``shac.finetune``) are refused in a recipe
or an override, with the new spelling; in a stored recipe (a run folder, a policy file) they are
read as the stages they meant (:func:`saved_config`).

Examples:
    >>> list(load_config("E1").stages), list(load_config("E1_sensors").stages), list(load_config("E2_sensors").stages)
    (['teacher', 'distill', 'apg'], ['ddpg', 'apg'], ['ddpg'])
    >>> list(load_config("E1", ["distill.teacher=seeds/E1_state_0"]).stages)   # a teacher named: no teacher stage
    ['distill', 'apg']
    >>> load_config("E2", ["apg.finetune=true"])
    Traceback (most recent call last):
    ...
    ks_torchrl.pipeline.checks.RecipeError: override: apg.finetune is now a stage: write stages=[ddpg,apg]
"""
from __future__ import annotations

import copy
from importlib import resources
from pathlib import Path

from omegaconf import DictConfig, OmegaConf, read_write
from omegaconf.errors import OmegaConfBaseException

from ..solver.actuation import RENAMED as RENAMED_NORMALISATIONS
from .checks import check_seed
from .schema import (ALWAYS_CHECKED, FIRST_STAGES, MODEL_STAGES, STAGE_SCHEMAS, STAGE_SECTIONS, TEACHER_FROM_STAGE,
                     RecipeError, TrainConfig, require_labels)
from .shipped import labels_file, policy_file, shipped_labels, shipped_policy  # noqa: F401  (their old home)

#: The recipes, package data (``ks_torchrl/recipes``; ``recipes/`` of the repository links to it),
#: so that an installed wheel has them too.
RECIPE_DIR = Path(str(resources.files("ks_torchrl") / "recipes"))


def _old_spelling(raw, what: str) -> None:
    """Refuse the flags that chose the stages before ``stages`` (one line with the new spelling)."""
    raw = raw if isinstance(raw, dict) else OmegaConf.to_container(raw)
    algorithm = (raw.get("loss") or {}).get("algorithm")
    if algorithm in ("apg", "shac", "distill"):
        raise RecipeError(f"{what}: loss.algorithm={algorithm} is now a stage: write stages=[{algorithm}]")
    for stage in ("apg", "shac"):
        if "finetune" in (raw.get(stage) or {}):
            write = f"write stages=[ddpg,{stage}]" if raw[stage]["finetune"] else "remove it (stages lists the stages)"
            raise RecipeError(f"{what}: {stage}.finetune is now a stage: {write}")


def stages_of(container: dict) -> list:
    """The stages a stored recipe without ``stages`` meant by its flags (``loss.algorithm``,
    ``apg.finetune``, ``shac.finetune``)."""
    algorithm = (container.get("loss") or {}).get("algorithm", "ddpg")
    stages = [algorithm if algorithm in ("apg", "shac", "distill") else "ddpg"]
    for stage in ("apg", "shac"):   # a fine-tuning followed ddpg, td3 or distill only
        if (container.get(stage) or {}).get("finetune") and stages[0] in ("ddpg", "distill"):
            stages.append(stage)
    return stages


def translate_old(container: dict) -> dict:
    """A stored recipe of the flags' spelling in the stages' spelling (a copy; others unchanged):
    ``stages`` from the flags, ``loss.algorithm`` the ddpg stage's loss, ``shac.tau`` and
    ``distill.mpc_tau`` the ``apg.tau`` that both read then."""
    if "stages" in container:
        return container
    new = copy.deepcopy(container)
    new["stages"] = stages_of(container)
    loss, apg = new.setdefault("loss", {}), new.setdefault("apg", {})
    if loss.get("algorithm") in ("apg", "shac", "distill"):
        loss["algorithm"] = "ddpg"
    for stage in ("apg", "shac"):
        new.setdefault(stage, {}).pop("finetune", None)
    if "tau" in apg:
        new["shac"].setdefault("tau", apg["tau"])
        new.setdefault("distill", {}).setdefault("mpc_tau", apg["tau"])
    return new


def available_recipes(recipe_dir: Path = RECIPE_DIR) -> list[str]:
    return sorted(p.stem for p in recipe_dir.glob("*.yaml"))


def _recipe_file(name: str, recipe_dir: Path) -> Path:
    path = Path(name)
    if path.suffix in (".yaml", ".yml") and path.exists():
        return path
    path = recipe_dir / f"{name}.yaml"
    if not path.exists():
        raise RecipeError(f"unknown recipe {name!r}; valid recipes: {', '.join(available_recipes(recipe_dir))}")
    return path


def _load_chain(name: str, recipe_dir: Path, seen=()) -> list[DictConfig]:
    if name in seen:
        raise RecipeError(f"recipe base cycle: {' -> '.join([*seen, name])}")
    path = _recipe_file(name, recipe_dir)
    raw = OmegaConf.load(path)
    _old_spelling(raw, f"recipe {str(path)!r}")
    parent = raw.get("base", "")
    chain = _load_chain(parent, recipe_dir, (*seen, name)) if parent else []
    return [*chain, raw]


def _merge(schema, parts, what):
    try:
        return OmegaConf.merge(schema, *parts)
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None) or ""
        text = str(err.msg if hasattr(err, "msg") else err).strip().splitlines()[0]   # OmegaConf adds lines of context
        raise RecipeError(f"{what}: invalid key or value {key!r}: {text}") from None


def load_config(recipe: str = "E2", overrides=(), recipe_dir: Path = RECIPE_DIR) -> DictConfig:
    """Recipe ``recipe`` (name in ``recipes/`` or a YAML path) with ``key=value`` overrides, validated."""
    schema = OmegaConf.structured(TrainConfig)
    cfg = _merge(schema, _load_chain(recipe, recipe_dir), f"recipe {recipe!r}")
    dotlist = []
    for item in overrides:
        if "=" not in item:
            raise RecipeError(f"override {item!r} is not of the form key=value")
        if item.partition("=")[0] in ("recipe", "overrides"):
            raise RecipeError(f"override {item!r}: {item.partition('=')[0]} is set from the recipe and the "
                              "overrides given, not overridden")
        dotlist.append(item)
    if dotlist:
        try:
            over = OmegaConf.from_dotlist(dotlist)
        except OmegaConfBaseException as err:
            raise RecipeError(f"cannot parse overrides {dotlist}: {err}") from None
        _old_spelling(over, "override")
        cfg = _merge(cfg, [over], "override")
    cfg.recipe, cfg.overrides = str(recipe), dotlist
    drop_named_teacher(cfg)
    validate(cfg)
    OmegaConf.set_readonly(cfg, True)
    return cfg


def drop_named_teacher(cfg: DictConfig) -> None:
    """A distillation that names its teacher (``distill.teacher=<policy file or shipped name>`` or
    ``mpc``) has no teacher stage to run: the stage is dropped from ``stages`` (the fast path of
    ``distill.teacher=seeds/E1_state_0``; ``ks-torchrl recipe`` shows the list that runs)."""
    if "teacher" in cfg.stages and cfg.distill.teacher != TEACHER_FROM_STAGE:
        cfg.stages = [s for s in cfg.stages if s != "teacher"]


#: What the teacher's recipe takes from the run's: the plant and its costs, the evaluation, the logger,
#: the seed and how the run computes (threads, compilation, checkpoints).
TEACHER_TAKES = ("seed", "threads", "compile", "cudagraphs", "checkpoint_every", "env", "eval", "logger")


def teacher_config(cfg: DictConfig) -> DictConfig:
    """The recipe of the run's teacher stage, checked as any recipe is: ``teacher.recipe`` (or, where
    it is empty, the run's base recipe read with ``network.actor_key=state``), with the run's
    :data:`TEACHER_TAKES` settings, then ``teacher.overrides``. It trains a full-state actor of the
    run's plant and target and has no teacher stage of its own.

    Examples:
        >>> t = teacher_config(load_config("E1", ["seed=5", "env.horizon=100"]))
        >>> t.name, t.seed, t.env.horizon, t.network.actor_key, list(t.stages)
        ('E1_state', 5, 100, 'state', ['ddpg', 'apg'])
    """
    t = cfg.teacher
    recipe = t.recipe or cfg.base
    if not recipe:
        raise RecipeError("teacher.recipe is empty and the recipe has no base recipe to read with "
                          "network.actor_key=state: name the teacher's recipe (teacher.recipe=<name>)")
    taken = {key: OmegaConf.to_container(cfg[key]) if isinstance(cfg[key], DictConfig) else cfg[key]
             for key in TEACHER_TAKES}
    if not t.recipe:
        taken["network"] = {"actor_key": "state"}
    parts = [*_load_chain(recipe, RECIPE_DIR), OmegaConf.create(taken)]
    if t.overrides:
        try:
            parts.append(OmegaConf.from_dotlist([str(o) for o in t.overrides]))
        except OmegaConfBaseException as err:
            raise RecipeError(f"cannot parse teacher.overrides {list(t.overrides)}: {err}") from None
    tcfg = _merge(OmegaConf.structured(TrainConfig), parts, f"teacher.recipe={recipe!r}")
    tcfg.recipe, tcfg.overrides = recipe, [str(o) for o in t.overrides]
    drop_named_teacher(tcfg)
    if "teacher" in tcfg.stages:
        raise RecipeError(f"teacher.recipe={recipe!r} has a teacher stage of its own (stages={list(tcfg.stages)})")
    try:
        validate(tcfg)
    except RecipeError as err:
        raise RecipeError(f"teacher.recipe={recipe!r}: {err}") from None
    for what, theirs, ours in (("network.actor_key", tcfg.network.actor_key, "state"),
                               ("env.system", tcfg.env.system, cfg.env.system),
                               ("env.target", tcfg.env.target, cfg.env.target)):
        if theirs != ours:
            raise RecipeError(f"teacher.recipe={recipe!r} has {what}={theirs!r}; the distill stage's teacher "
                              f"needs {ours!r}")
    OmegaConf.set_readonly(tcfg, True)
    return tcfg


#: What the pretrain stage's recipe takes from the run's: the seed and how the run computes (its
#: plant, evaluation and networks are its own; the networks must equal the run's).
PRETRAIN_TAKES = ("seed", "threads", "compile", "cudagraphs", "checkpoint_every")


def pretrain_config(cfg: DictConfig) -> DictConfig:
    """The recipe of the run's pretrain stage, checked as any recipe is: ``pretrain.recipe`` with the
    run's :data:`PRETRAIN_TAKES` settings and logger, then ``pretrain.overrides``. It trains the run's
    actor on its own plant (a local policy where it learns best), so its ``network`` section and
    frame history equal the run's (a dense actor: its actuators and sensors too).

    Examples:
        >>> p = pretrain_config(load_config("L88_E2", ["seed=5"]))
        >>> p.name, p.seed, p.env.L, p.env.n_actuators, list(p.stages)
        ('L22_E2_local', 5, 22.0, 4, ['teacher', 'distill', 'apg'])
    """
    recipe = cfg.pretrain.recipe
    taken = [f"{key}={cfg[key]}" for key in PRETRAIN_TAKES] + [str(o) for o in cfg.pretrain.overrides]
    try:
        pcfg = load_config(recipe, taken)
    except RecipeError as err:
        raise RecipeError(f"pretrain.recipe={recipe!r}: {err}") from None
    if "pretrain" in pcfg.stages:
        raise RecipeError(f"pretrain.recipe={recipe!r} has a pretrain stage of its own (stages={list(pcfg.stages)})")
    keys = [f"network.{k}" for k in cfg.network] + ["env.frame_stack", "env.action_bound"]
    if cfg.network.actor != "local":   # a dense actor's input and output sizes are the plant's
        keys += ["env.n_actuators", "env.n_sensors"]
    for key in keys:
        theirs, ours = OmegaConf.select(pcfg, key), OmegaConf.select(cfg, key)
        if theirs != ours:
            raise RecipeError(f"pretrain.recipe={recipe!r} has {key}={theirs!r}; the run's actor has {ours!r}")
    with read_write(pcfg):
        pcfg.logger = cfg.logger
    OmegaConf.set_readonly(pcfg, True)
    return pcfg


def saved_config(container: dict) -> DictConfig:
    """A recipe stored in a checkpoint or policy file, merged onto the schema: keys added to the
    schema after it was saved get their defaults, a recipe of the flags' spelling gets its stages
    (:func:`translate_old`), and values renamed since then (an ``env.actuator_normalisation`` of
    ``"seed"``, now ``"std"``) get their new names."""
    cfg = OmegaConf.merge(OmegaConf.structured(TrainConfig), translate_old(container))
    old = cfg.env.actuator_normalisation
    if old in RENAMED_NORMALISATIONS:
        with read_write(cfg):
            cfg.env.actuator_normalisation = RENAMED_NORMALISATIONS[old]
    return cfg


def check_stages(stages) -> None:
    """The stage list: known names, each once, the stages that train from scratch first."""
    stages = list(stages)
    text = f"stages={stages}"
    if not stages:
        raise RecipeError(f"{text}: a recipe lists at least one stage ({', '.join(STAGE_SECTIONS)})")
    for name in stages:
        if name not in STAGE_SECTIONS:
            raise RecipeError(f"{text}: {name!r} is not a stage; stages: {', '.join(STAGE_SECTIONS)}")
    if len(set(stages)) < len(stages):
        raise RecipeError(f"{text}: a stage is listed twice")
    if "teacher" in stages[1:]:
        raise RecipeError(f"{text}: the teacher stage comes first")
    trained = stages[1:] if stages[0] != "teacher" else stages[2:]   # after the teacher: the distill stage
    later = [s for s in trained if s in FIRST_STAGES]
    if later:
        raise RecipeError(f"{text}: the {later[0]} stage trains from scratch, so it comes first")


def validate(cfg: DictConfig) -> None:
    """Every check of a merged recipe: the top-level keys (``seed``), the stage list, each section
    beside its schema, the stages' own sections, and the rules spanning sections."""
    check_seed(cfg)
    check_stages(cfg.stages)
    for name, schema in ALWAYS_CHECKED.items():
        schema.check(cfg[name], cfg)
    for name in cfg.stages:
        if name in STAGE_SCHEMAS:
            STAGE_SCHEMAS[name].check(cfg[name], cfg)
    if "teacher" in cfg.stages:
        teacher_config(cfg)   # the teacher's recipe fails here too, before a run folder exists
    if "pretrain" in cfg.stages:
        pretrain_config(cfg)
    model = [s for s in cfg.stages if s in MODEL_STAGES]
    if model and (cfg.env.sensor_noise > 0 or cfg.env.observation_delay > 0):
        raise RecipeError(f"the {model[0]} stage uses the model, which has no sensor noise or delay (env.sensor_noise="
                          f"{cfg.env.sensor_noise}, env.observation_delay={cfg.env.observation_delay})")


__all__ = ["PRETRAIN_TAKES", "RECIPE_DIR", "RecipeError", "TEACHER_TAKES", "available_recipes", "check_stages", "drop_named_teacher",
           "labels_file", "load_config", "pretrain_config", "teacher_config",
           "policy_file", "require_labels", "saved_config", "shipped_labels", "shipped_policy", "stages_of",
           "translate_old", "validate"]
