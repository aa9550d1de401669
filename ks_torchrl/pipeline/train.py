"""Training: ``ks-torchrl train recipe=E2 key=value ...`` (``make train TARGET=E2``) runs the recipe's stages.

recipe -> run folder (or ``resume=<run dir>``) -> each stage of ``stages`` in turn
(:mod:`ks_torchrl.pipeline.stages`): built from the recipe and the policy the stage before hands
on, trained to its end -> the evaluation of the last stage's policy in ``eval.json``. A stage
followed by another keeps its policies as ``policy_<stage>.pt`` and ``policy_<stage>_best.pt``;
its figures (its statistics and its evaluation) go to ``checkpoints/<stage>.json`` and to
``eval.json`` (``eval.json[<stage>]`` and ``eval.json["stages"]``). A resumed run goes on in the
stage where it stopped. What a run writes: :mod:`ks_torchrl.pipeline.run`.
"""
from __future__ import annotations

import json

from omegaconf import DictConfig, OmegaConf

from .checkpoint import POLICY_FORMAT, TRAINING_FORMAT, CheckpointError, load_checked
from .config import load_config, saved_config
from .evaluate import evaluate_policy, load_policy
from .faults import StopRequest
from .run import RunFolder
from .stages import STAGES, Policy

#: What a stage's checkpoint holds at least, by stage.
REQUIRED = {"ddpg": ("config", "loss", "buffer", "frames"), "apg": ("config", "actor", "loop_iteration"),
            "shac": ("config", "actor", "loop_iteration"), "distill": ("config", "actor", "round"),
            "teacher": ("config", "teacher"), "pretrain": ("config", "teacher")}


def train(recipe: str = "E2", overrides=(), log=print) -> dict:
    """Train from a recipe (or resume a run with ``resume=<run dir>``), then evaluate.

    The run folder is locked for the process (a second process on it refuses); SIGTERM and
    SIGINT stop the run at its stage's next safe point with a checkpoint and raise
    :class:`~ks_torchrl.pipeline.faults.Interrupted`, whose message is the ``resume=`` command.
    """
    cfg = load_config(recipe, [o for o in overrides if not o.startswith("resume=")])
    resume = next((o.split("=", 1)[1] for o in overrides if o.startswith("resume=")), "") or cfg.resume
    if resume:
        run = RunFolder(resume, cfg)
        if not run.path.is_dir():
            raise CheckpointError(f"no checkpoint at {run.path / 'checkpoints'}: there is no run folder {run.path}")
        run.acquire()
    else:
        run = RunFolder.new(cfg)
    try:
        if resume and run.lock.took_over:
            log(f"took over the lock of {run.path} left by {run.lock.took_over} (that process is gone)")
        with StopRequest() as stop:
            return run_in(cfg, run, stop, log, resume=bool(resume))
    finally:
        run.lock.release()


def run_in(cfg: DictConfig, run: RunFolder, stop: StopRequest, log, resume: bool | None = None) -> dict:
    """Train ``cfg`` in the folder ``run``, then evaluate: its ``eval.json``. ``resume=True``: from
    the folder's checkpoints (the recipe it was started with; none is a CheckpointError);
    ``None`` (a teacher stage's folder): from its checkpoints where it has any, else fresh."""
    checkpoints = {}
    if resume or (resume is None and run.stage_checkpoints(STAGES)):
        cfg, checkpoints = read_checkpoints(run)
        run.cfg = cfg
        name, ckpt = next(reversed(checkpoints.items()))
        log(f"resuming {run.path} in the {name} stage (stages {list(cfg.stages)}) at {position(ckpt)}")
    return run_stages(cfg, run, checkpoints, stop, log)


def position(ckpt: dict) -> str:
    if ckpt.get("stage") in ("teacher", "pretrain"):
        return f"the {ckpt['stage']} stage's run ({ckpt['stage']}/)"
    if "frames" in ckpt and "buffer" in ckpt:
        return f"{ckpt['frames']} frames, {ckpt['updates']} updates"
    if "round" in ckpt:
        return f"distillation round {ckpt['round']}"
    return f"{ckpt.get('stage', 'apg').upper()} iteration {ckpt['loop_iteration']}"


def read_checkpoints(run: RunFolder) -> tuple[DictConfig, dict]:
    """The recipe of a run folder and ``{stage: checkpoint}`` of the stage where it stopped (the last
    of its stages with a checkpoint), read without running code; the older layout's files too."""
    files = run.stage_checkpoints(STAGES)
    if not files:
        raise CheckpointError(f"no checkpoint in {run.path / 'checkpoints'}: the run stopped before its first "
                              f"checkpoint; start it again")
    try:
        stages = list(saved_config(OmegaConf.to_container(OmegaConf.load(run.path / "config.yaml"))).stages)
    except Exception:   # no config.yaml, or one that does not read: the recipe of the first checkpoint found
        name, path = next(iter(files.items()))
        stages = list(saved_config(load_checked(path, TRAINING_FORMAT, required=REQUIRED[name])["config"]).stages)
    for name in reversed(stages):
        if name in files:
            ckpt = load_checked(files[name], TRAINING_FORMAT, required=REQUIRED[name])
            if ckpt.get("stage", "ddpg" if "buffer" in ckpt else "apg") == name:
                return saved_config(ckpt["config"]), {name: ckpt}
    raise CheckpointError(f"no checkpoint of the stages {stages} in {run.path / 'checkpoints'}")


def run_stages(cfg: DictConfig, run: RunFolder, checkpoints: dict, stop: StopRequest, log) -> dict:
    """The recipe's stages in turn, from where the run stopped (``checkpoints``: ``{stage: checkpoint}``
    of the stage it stopped in; the stages before it ended), then the evaluation."""
    names = list(cfg.stages)
    at = names.index(next(iter(checkpoints))) if checkpoints else 0
    records, handed_on, first_built = {}, None, None
    for i, name in enumerate(names):
        last, record = i == len(names) - 1, run.stage_record(name)
        if i < at:   # it ended before the stage the run stopped in
            records[name] = json.loads(record.read_text()) if record.is_file() else ended_stage(cfg, run, name, log)
            continue
        if record.is_file() and not last:   # it ended; the run stopped before the next stage's first checkpoint
            records[name] = json.loads(record.read_text())
            handed_on = policy_of(STAGES[name].kept_policy(run), f"the {name} stage", STAGES[name].hands_on)
            continue
        if name not in checkpoints:
            run.best_score = None   # a stage's best validated policy is its own
        nested = {"runner": run_in} if getattr(STAGES[name], "nested", False) else {}   # the teacher stage's run
        stage = STAGES[name](cfg, run, log=log, stop=stop, policy=None if name in checkpoints else handed_on, **nested)
        first_built = first_built or stage
        if name in checkpoints:
            stage.load_state_dict(checkpoints[name])
        else:
            stage.begin()
        stats = stage.train()
        log(stage.describe(stats) + f"; policy in {run.path / 'policy.pt' if stage.hands_on == 'start' else stage.kept_policy(run)}")
        if last:
            return finish(cfg, run, stage, stats, records, first_built, log)
        records[name] = end_stage(cfg, run, stage, stats, names[i + 1], log)
        handed_on = stage.hand_on()
    raise AssertionError("a recipe has at least one stage")


def end_stage(cfg: DictConfig, run: RunFolder, stage, stats: dict, following: str, log) -> dict:
    """A stage followed by another: its policy's evaluation, its policies kept as
    ``policy_<stage>.pt`` and ``policy_<stage>_best.pt``, its figures in ``checkpoints/<stage>.json``."""
    name = stage.name
    before = stage.evaluation() or evaluate_policy(cfg, stage.actor)
    before.update(frames=stats["frames"], updates=stats["updates"], train_wall_s=stats["wall_s"],
                  policy=str(stage.kept_policy(run).relative_to(run.path)))
    log(f"{name} policy: {before['successes']}/{before['n']} within {cfg.eval.success_within:g}; "
        f"then the {following} stage")
    for policy in ("policy", "policy_best"):
        kept = run.path / f"{policy.replace('policy', f'policy_{name}')}.pt"
        if (run.path / f"{policy}.pt").exists() and not kept.exists():   # a resumed run keeps the first ones
            (run.path / f"{policy}.pt").replace(kept)
    record = {"stats": _plain(stats), "extra": stage.extra(stats), "evaluation": before}
    run.write_eval(record, run.stage_record(name))
    return record


def ended_stage(cfg: DictConfig, run: RunFolder, name: str, log) -> dict:
    """The record of a stage that ended in a run folder of the older layout (no ``checkpoints/<stage>.json``):
    the stage rebuilt from its final checkpoint, its statistics and its final policy's evaluation."""
    path = run.stage_checkpoints([name]).get(name)
    if path is None:
        raise CheckpointError(f"{run.path}: the {name} stage ended but its checkpoint is gone; start the run again")
    stage = STAGES[name](cfg, run, log=log)
    stage.load_state_dict(load_checked(path, TRAINING_FORMAT, required=REQUIRED[name]))
    stats = stage.summary()
    before = evaluate_policy(cfg, stage.actor)
    before.update(frames=stats["frames"], updates=stats["updates"], train_wall_s=0.0, policy=f"policy_{name}.pt")
    return {"stats": _plain(stats), "extra": stage.extra(stats), "evaluation": before}


def policy_of(path, source: str, role: str = "start") -> Policy:
    """The policy of a policy file as a stage hands it on (a teacher's: its ``source`` is the file)."""
    ckpt = load_checked(path, POLICY_FORMAT, required=("config", "actor", "critic"))
    return Policy(ckpt["actor"], ckpt["critic"], str(path) if role == "teacher" else source, role)


def finish(cfg: DictConfig, run: RunFolder, stage, stats: dict, records: dict, first_built, log) -> dict:
    """The end of a run: the final and the best validated policy on the evaluation bank, in ``eval.json``
    with the figures of every stage."""
    records = {**records, stage.name: {"stats": _plain(stats), "extra": stage.extra(stats)}}
    first = next(iter(records.values()))["stats"]
    result = evaluate_policy(cfg, stage.actor)
    for name, record in records.items():
        result.update(record["extra"])
        if "evaluation" in record:
            result[name] = record["evaluation"]
    result.update(frames=first["frames"], updates=first["updates"],
                  train_wall_s=sum(r["stats"]["wall_s"] for r in records.values()),
                  validations=first.get("validations"), resident_memory_mb=first.get("memory_mb"),
                  run_dir=str(run.path), policy="policy.pt", commit=run.commit)
    result["stages"] = {name: {**r["stats"], **{k: r.get("evaluation", result)[k] for k in ("successes", "n")}}
                        for name, r in records.items()}
    best = run.path / "policy_best.pt"
    if best.exists():
        best_result = evaluate_policy(cfg, load_policy(best)[1])
        log(f"final policy: {result['successes']}/{result['n']}; best validated policy: "
            f"{best_result['successes']}/{best_result['n']}")
        result["best_validated"] = best_result
    if first_built is not None and hasattr(first_built, "log_scalars"):
        first_built.log_scalars({"eval/success_rate": result["success_rate"],
                                 "eval/final_distance": sum(result["final_distance"]) / result["n"],
                                 **{f"eval/{n}_success_rate": r["evaluation"]["success_rate"]
                                    for n, r in records.items() if "evaluation" in r}})
    return run.write_eval(result)


def _plain(stats: dict) -> dict:
    """A stage's statistics without its per-iteration lists (those are in its log and checkpoint)."""
    return {k: v for k, v in stats.items() if not isinstance(v, list) or k == "memory_mb"}


__all__ = ["REQUIRED", "read_checkpoints", "run_in", "run_stages", "train"]
