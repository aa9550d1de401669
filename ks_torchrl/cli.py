"""Command line: ``ks-torchrl <command> [options]``; every command that reports numbers takes ``--json``."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _print(result, as_json: bool, text: str | None = None) -> None:
    if as_json:
        json.dump(result, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        print(text if text is not None else result)


def cmd_solutions(args) -> int:
    from .solver import solutions

    if args.regenerate:
        solutions.regenerate(log=(lambda *a: print(*a, file=sys.stderr)) if args.json else print)
    rows = solutions.report()
    _print(rows, args.json, solutions.format_table(rows))
    return 0


def cmd_lyapunov(args) -> int:
    from .solver import ks_solver
    from .solver.lyapunov import lyapunov_exponents

    solver = ks_solver(scheme=args.scheme, dt=args.dt)
    result = lyapunov_exponents(solver, n_exponents=args.n_exponents, t_end=args.t_end,
                                n_trajectories=args.trajectories, seed=args.seed)
    text = "\n".join([f"Lyapunov exponents over {result['n_trajectories']} runs of {result['t_end']:g} time units "
                      f"({result['wall_s']:.1f} s):"]
                     + [f"  lambda_{i + 1} = {e:+.4f} +- {s:.4f}" for i, (e, s) in
                        enumerate(zip(result["exponents"], result["stderr"]))]
                     + [f"  mean energy = {result['mean_energy']:.4f}"])
    _print(result, args.json, text)
    return 0


def cmd_bench(args) -> int:
    from .analysis import bench

    suites = list(bench.SUITES) if args.suite == "all" else [args.suite]
    out, texts = {"machine": bench.machine()}, []
    for name in suites:
        run, fmt = bench.SUITES[name]
        rows = run()
        out[name] = rows
        texts.append(f"== {name}\n{fmt(rows)}")
    if args.json and len(suites) == 1:
        _print(out[suites[0]], True)
    else:
        _print(out, args.json, f"machine: {out['machine']}\n" + "\n".join(texts))
    return 0


def _split_overrides(items, names=("recipe", "checkpoint", "target", "n", "t_end")):
    """The ``key=value`` arguments whose key is in ``names``, and the rest (recipe overrides)."""
    named, rest = {}, []
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"argument {item!r} is not of the form key=value")
        if key in names:
            named[key] = value
        else:
            rest.append(item)
    return named, rest


def _one_line(err) -> str:
    """An error message on one line: OmegaConf's add lines of context (``full_key: ...``,
    ``object_type=...``) that repeat the key the message names; they are left out."""
    lines = [line.strip() for line in str(err).splitlines()]
    return "; ".join(line for line in lines
                     if line and not line.startswith(("full_key:", "reference_type=", "object_type=")))


def _recipe_args(items, command: str):
    """``(recipe name, overrides)`` of ``train``'s and ``recipe``'s arguments: ``recipe=<name>`` (or,
    for ``recipe``, the name alone as the first argument; default E2) and ``key=value`` overrides."""
    items = list(items)
    name = None
    if command == "recipe" and items and "=" not in items[0]:
        name = items.pop(0)
    # an item that is not key=value stays among the overrides: load_config names it (RecipeError)
    recipes = [item.partition("=")[2] for item in items if item.startswith("recipe=")]
    rest = [item for item in items if not item.startswith("recipe=")]
    if len(recipes) + (name is not None) > 1:
        from .pipeline.config import RecipeError

        raise RecipeError(f"more than one recipe given: {', '.join(([name] if name else []) + recipes)}")
    return name or (recipes[0] if recipes else "E2"), rest


#: Exit status of a run stopped by a dead collector worker: EX_TEMPFAIL of sysexits.h, "try again"
#: (a scheduler may requeue it: ``resume=`` completes the run).
EXIT_WORKER_LOST = 75


def cmd_train(args) -> int:
    from .pipeline.checkpoint import CheckpointError
    from .pipeline.config import RecipeError
    from .pipeline.faults import Interrupted, RunFolderBusy, WorkerLost
    from .pipeline.train import train

    try:
        recipe, rest = _recipe_args(args.overrides, "train")
        result = train(recipe, rest, log=lambda *a: print(*a, file=sys.stderr))
    except (RecipeError, CheckpointError, RunFolderBusy, FloatingPointError) as err:
        print(f"ks-torchrl train: {_one_line(err)}", file=sys.stderr)
        return 2
    except Interrupted as err:   # pre-empted (SIGTERM) or Ctrl-C: checkpoint written, 128 + signal
        print(f"ks-torchrl train: {err}", file=sys.stderr)
        return err.exit_code
    except WorkerLost as err:
        print(f"ks-torchrl train: {err}", file=sys.stderr)
        return EXIT_WORKER_LOST
    _print(result, args.json, _eval_text(result))
    return 0


def cmd_convert(args) -> int:
    """Training checkpoints written before ks_torchrl stored only plain types, rewritten as plain
    types (:func:`~ks_torchrl.pipeline.checkpoint.convert_checkpoint`); read without running code."""
    from .pipeline.checkpoint import CheckpointError, convert_checkpoint

    results = []
    for path in args.paths:
        try:
            results.append(convert_checkpoint(path))
        except CheckpointError as err:
            print(f"ks-torchrl convert: {_one_line(err)}", file=sys.stderr)
            return 2
    text = "\n".join(f"{r['path']}: converted (the original kept as {r['kept']})" if r["converted"]
                     else f"{r['path']}: holds only plain types already, left as it is" for r in results)
    _print(results, args.json, text)
    return 0


def cmd_recipe(args) -> int:
    """The resolved recipe: what ``train`` builds from the same arguments (``load_config``)."""
    from omegaconf import OmegaConf

    from .pipeline.config import RecipeError, load_config

    try:
        recipe, rest = _recipe_args(args.overrides, "recipe")
        if any(item.startswith("resume=") for item in rest):
            raise RecipeError("resume=: a resumed run keeps the recipe it was started with (config.yaml in its "
                              "run folder)")
        cfg = load_config(recipe, rest)
    except RecipeError as err:
        print(f"ks-torchrl recipe: {_one_line(err)}", file=sys.stderr)
        return 2
    if args.json:
        _print(OmegaConf.to_container(cfg, resolve=True), True)
    else:
        sys.stdout.write(OmegaConf.to_yaml(cfg))
    return 0


def _eval_text(r: dict) -> str:
    times = [t for t in r["time_to_target"] if t is not None]
    worst = f"{max(times):.1f}" if times else "-"
    median = f"{sorted(times)[len(times) // 2]:.1f}" if times else "-"
    ci = r.get("success_rate_ci95")
    ci = f" [95 % CI {100 * ci[0]:.0f}-{100 * ci[1]:.0f} %]" if ci else ""
    return (f"target {r['target']}: {r['successes']}/{r['n']} successes{ci} over {r['t_end']:.0f} time units; "
            f"{r.get('reached', len(times))}/{r['n']} reached and held; "
            f"time to target median {median}, worst {worst}; mean final distance "
            f"{sum(r['final_distance']) / r['n']:.3f}; mean |a| {r['mean_action_norm']:.3f}")


#: Starts of ``ks-torchrl evaluate`` when ``n`` is not given (a shipped policy's recipe may say 15).
DEFAULT_EVAL_N = 128


def _number(named: dict, key: str, kind):
    """``named[key]`` as ``kind`` (None when absent); a bad value is a ValueError naming it."""
    if key not in named:
        return None
    try:
        return kind(named[key])
    except ValueError:
        raise ValueError(f"{key}={named[key]!r} is not {'an integer' if kind is int else 'a number'}") from None


def _read_starts(path: str, size: int):
    """The ``(n, size)`` states of the ``.npy`` file ``path`` as a :class:`StateList`; a file that
    cannot be read or holds no such array is a ValueError naming it."""
    import numpy as np

    from .plant.initial import StateList

    try:
        with open(path, "rb") as f:
            magic = f.read(len(np.lib.format.MAGIC_PREFIX))
            if magic != np.lib.format.MAGIC_PREFIX:
                kind = "a .npz archive, not a .npy file" if magic.startswith(b"PK") else "not a .npy file"
                raise ValueError(f"starts={path}: {kind} (write one with numpy.save)")
            f.seek(0)
            states = np.lib.format.read_array(f, allow_pickle=False)
    except FileNotFoundError:
        raise ValueError(f"starts={path}: no such file") from None
    except IsADirectoryError:
        raise ValueError(f"starts={path}: a directory, not a .npy file") from None
    except OSError as err:
        raise ValueError(f"starts={path}: cannot read it: {err.strerror or err}") from None
    except ValueError as err:
        if str(err).startswith(f"starts={path}"):
            raise
        raise ValueError(f"starts={path}: not a readable .npy array: {_one_line(err)}") from None
    if states.dtype.kind not in "fiu":
        raise ValueError(f"starts={path}: the array must hold real numbers, got dtype {states.dtype}")
    try:
        return StateList(states, size=size)
    except ValueError as err:
        raise ValueError(f"starts={path}: {err}") from None


def _check_writable(path: str) -> None:
    """A ValueError naming ``save_starts=path`` when its folder is missing or not writable (checked
    before the evaluation runs)."""
    import os
    from pathlib import Path

    folder = Path(path).resolve().parent
    if Path(path).is_dir():
        raise ValueError(f"save_starts={path}: a directory, not a file name")
    if not folder.is_dir():
        raise ValueError(f"save_starts={path}: no such folder {str(folder)!r}")
    if not os.access(folder, os.W_OK):
        raise ValueError(f"save_starts={path}: folder {str(folder)!r} is not writable")


def _save_starts(path: str, starts) -> None:
    import numpy as np

    try:
        with open(path, "wb") as f:
            np.save(f, starts.numpy().astype(np.float64))
    except OSError as err:
        raise ValueError(f"save_starts={path}: cannot write it: {err.strerror or err}") from None


def cmd_evaluate(args) -> int:
    from .pipeline.checkpoint import CheckpointError
    from .envs.make import bank_seed_of
    from .envs.systems import get_system
    from .pipeline.evaluate import evaluate_policy, load_policy

    valid = ("checkpoint", "target", "n", "t_end", "bank", "starts", "save_starts", "reference")
    named, rest = _split_overrides(args.overrides, valid)
    if rest:
        raise SystemExit(f"unknown arguments {rest}; evaluate takes {', '.join(f'{k}=' for k in valid)}")
    if "checkpoint" not in named:
        raise SystemExit("evaluate needs checkpoint=<policy.pt, checkpoints/latest.pt, or E1|E2|E3 for a shipped policy>")
    try:
        if "starts" in named and "bank" in named:
            raise ValueError(f"starts={named['starts']} and bank={named['bank']} both name the starts; give one")
        n = _number(named, "n", int)
        t_end = _number(named, "t_end", float)
        bank = named.get("bank", "evaluation")
        seed = bank_seed_of(bank)
        cfg, actor, _ = load_policy(named["checkpoint"], named.get("target"))
        initial = None
        if "starts" in named:   # the user's states, in order (n: all of them by default)
            size = int(get_system(cfg.env.system).target_state(cfg.env.target).shape[-1])
            initial = _read_starts(named["starts"], size)
            n = len(initial) if n is None else n
        n = DEFAULT_EVAL_N if n is None else n
        if "save_starts" in named:
            _check_writable(named["save_starts"])
        result = evaluate_policy(cfg, actor, n=n, t_end=t_end, bank_seed=None if initial is not None else seed,
                                 initial=initial, return_starts="save_starts" in named)
        if "save_starts" in named:
            _save_starts(named["save_starts"], result.pop("starts"))
            result["save_starts"] = named["save_starts"]
        result = {**result, **({"starts": named["starts"]} if initial is not None else {"bank": bank})}
        if "reference" in named:   # start by start against a full-knowledge reference of the same starts
            from .analysis.optimal import against_reference
            result["reference"] = {"file": named["reference"],
                                   **against_reference(result, _read_json(named["reference"], "reference"),
                                                     within=cfg.eval.success_within)}
    except (CheckpointError, ValueError) as err:
        print(f"ks-torchrl evaluate: {_one_line(err)}", file=sys.stderr)
        return 2
    text = _eval_text(result)
    if "reference" in result:
        r = result["reference"]
        ratio = "-" if r["ratio_median"] is None else f"{r['ratio_median']:.2f} (p90 {r['ratio_p90']:.2f})"
        text += (f"\nagainst {r['file']}: {r['within']} within against the reference's {r['reference_within']} "
                 f"(80 %: {r['bar_80']}); per-start time ratio median {ratio} over {r['both_reached']} starts")
    _print(result, args.json, text)
    return 0


def cmd_figures(args) -> int:
    from .analysis.figures import EXPERIMENTS, format_summary, make_figures

    valid = {"target", "out", "experiments", "n", "t_end", "t_uncontrolled", "E1", "E2", "E3", "burgers",
             "ecdf_n", "references"}
    named, rest = _split_overrides(args.overrides, valid)
    if rest:
        raise SystemExit(f"unknown arguments {rest}; figures takes "
                         f"{', '.join(f'{k}=' for k in sorted(valid))}")
    experiments = named["experiments"].split(",") if "experiments" in named else EXPERIMENTS
    try:
        result = make_figures(
            target=named.get("target", "E2"), out=named.get("out", "runs/figures"), experiments=experiments,
            n=int(named.get("n", 15)), t_end=float(named.get("t_end", 100.0)),
            t_uncontrolled=float(named.get("t_uncontrolled", 3000.0)),
            policies={t: named[t] for t in ("E1", "E2", "E3", "burgers") if t in named},
            ecdf_n=int(named.get("ecdf_n", 128)), references=named.get("references", "docs/optimal"),
            log=lambda *a: print(*a, file=sys.stderr))
    except ValueError as err:
        print(f"ks-torchrl figures: {err}", file=sys.stderr)
        return 2
    text = "\n".join([f"wrote {path}" for path in result["written"].values()]
                     + ([format_summary(result["summary"]["rows"])] if result["summary"]["rows"] else []))
    _print(result, args.json, text)
    return 0


def _warm_start_controller(cfg, name: str):
    """``(cfg, policy)`` of the controller a warm start replays: ``lqr``/``lqg`` on ``cfg``'s plant,
    or a policy file or shipped target name, which must have been trained on that plant."""
    from .pipeline.evaluate import load_policy
    from .analysis.experiments import make_controller

    if name in ("lqr", "lqg"):
        return cfg, make_controller(name, cfg)
    pcfg, actor, _ = load_policy(name)
    for key in ("system", "target", "actuator_normalisation", "action_bound", "control_interval"):
        if pcfg.env[key] != cfg.env[key]:
            raise ValueError(f"warm_start={name}: its env.{key}={pcfg.env[key]!r} differs from this run's "
                             f"{cfg.env[key]!r}")
    return pcfg, actor


def cmd_optimal(args) -> int:
    from .analysis.optimal import closed_loop_actions, open_loop_optimal, per_start_ratios
    from .envs.make import bank_seed_of
    from .pipeline.checkpoint import CheckpointError, git_commit
    from .pipeline.config import RecipeError
    from .pipeline.faults import StopRequest

    valid = {"target", "recipe", "n", "horizon", "iters", "lr", "warm_start", "objective", "tau", "bank"}
    named, rest = _split_overrides(args.overrides, valid)   # the rest: recipe overrides (env.action_bound=1)
    try:
        cfg = _target_config(named, rest)
    except RecipeError as err:
        print(f"ks-torchrl optimal: {err}", file=sys.stderr)
        return 2
    try:
        n, horizon = _number(named, "n", int), _number(named, "horizon", float)
        n, horizon = 15 if n is None else n, 20.0 if horizon is None else horizon
        bank = named.get("bank", "evaluation")
        bank_seed = bank_seed_of(bank)
        if bank != "evaluation" and "warm_start" in named:
            raise ValueError(f"warm_start= runs on the evaluation bank; bank={bank} takes the zero start only")
        controller = _warm_start_controller(cfg, named["warm_start"]) if "warm_start" in named else None
        warm = closed_loop_actions(controller[0], controller[1], n, horizon)["action"] if controller else None
        _threads(cfg)
        commit = git_commit()   # the code that ran, read before a long run
        with StopRequest() as stop:   # SIGTERM/SIGINT: the iterations stop, the best so far is reported
            r = open_loop_optimal(cfg, n=n, horizon=horizon, iters=int(named.get("iters", 400)),
                                  lr=float(named.get("lr", 0.05)), warm_start=warm,
                                  objective=named.get("objective", "log_distance"),
                                  tau=float(named.get("tau", 0.25)), log=lambda *a: print(*a, file=sys.stderr),
                                  stop=stop, bank_seed=bank_seed)
            r["bank"] = bank
    except (ValueError, CheckpointError) as err:
        print(f"ks-torchrl optimal: {err}", file=sys.stderr)
        return 2
    if controller is not None:   # the controller's own (held) times on the same starts, and the ratios
        from .pipeline.evaluate import evaluate_policy

        own = evaluate_policy(controller[0], controller[1], n=n)
        r["controller"] = {"name": named["warm_start"], "successes": own["successes"],
                           "time_to_target": own["time_to_target"],
                           **per_start_ratios(own["time_to_target"], r["time_to_target"])}
    r["command"] = "ks-torchrl optimal " + " ".join(args.overrides) + (" --json" if args.json else "")
    r["commit"] = commit
    times = ", ".join("-" if t is None else f"{t:.2f}" for t in r["time_to_target"])
    text = (f"target {r['target']}: open-loop optimum over {r['horizon']:g} time units ({r['iters']} iterations, "
            f"{r['wall_s']:.0f} s): d < {cfg.eval.success_distance} within {cfg.eval.success_within:g} from "
            f"{r['within']}/{r['n']} starts, reached from {r['reached']}/{r['n']}\n  first times: {times}\n"
            f"  final distance median {sorted(r['final_distance'])[r['n'] // 2]:.3f}")
    if "controller" in r:
        c = r["controller"]
        med = "-" if c["ratio_median"] is None else f"{c['ratio_median']:.2f}"
        p90 = "-" if c["ratio_p90"] is None else f"{c['ratio_p90']:.2f}"
        text += (f"\n  {c['name']}: {c['successes']}/{r['n']} within {cfg.eval.success_within:g}; time / reference "
                 f"median {med}, 90th percentile {p90} over {c['both_reached']} starts reached by both")
    _print(r, args.json, text)
    if r.get("interrupted"):
        print(f"ks-torchrl optimal: stopped by {r['interrupted']} after {r['iters_done']} of {r['iters']} iterations; "
              "the result above is the best so far", file=sys.stderr)
        return 128 + stop.signum
    return 0


def _target_config(named: dict, rest: list):
    """The recipe of ``optimal`` and ``mpc``: ``recipe=`` (default: the target's), ``target=`` and overrides."""
    from .pipeline.config import load_config

    return load_config(named.get("recipe", named.get("target", "E2")),
                       ([f"env.target={named['target']}"] if "target" in named else []) + rest)


def _threads(cfg) -> None:
    """The recipe's ``threads`` (``threads=1`` beside another job: oversubscribed cores slow torch's
    parallel kernels several times over)."""
    import torch

    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)


def cmd_mpc(args) -> int:
    """The full-state receding-horizon controller on the evaluation starts (a reference; uses the model)."""
    from .analysis.optimal import receding_horizon
    from .pipeline.checkpoint import git_commit
    from .pipeline.config import RecipeError

    valid = {"target", "recipe", "n", "horizon", "iters", "first_iters", "t_end", "lr", "objective", "tau",
             "estimator", "window", "mhe_iters", "mhe_lr", "candidates", "replan"}
    named, rest = _split_overrides(args.overrides, valid)
    try:
        cfg = _target_config(named, rest)
        kwargs = {k: v for k, v in (("n", _number(named, "n", int)), ("horizon", _number(named, "horizon", float)),
                                    ("iters", _number(named, "iters", int)),
                                    ("first_iters", _number(named, "first_iters", int)),
                                    ("t_end", _number(named, "t_end", float)), ("lr", _number(named, "lr", float)),
                                    ("tau", _number(named, "tau", float))) if v is not None}
        if "objective" in named:
            kwargs["objective"] = named["objective"]
        kind = named.get("estimator", "none")
        if kind not in ("none", "mhe"):
            raise ValueError(f"estimator={kind!r} is not valid; valid values: none (the full state), mhe")
        mhe_keys = {k: v for k, v in (("window", _number(named, "window", float)), ("iters", _number(named, "mhe_iters", int)),
                                      ("lr", _number(named, "mhe_lr", float)),
                                      ("candidates", _number(named, "candidates", int)),
                                      ("replan", _number(named, "replan", int))) if v is not None}
        if mhe_keys.get("replan", 0) not in (0, 1):
            raise ValueError(f"replan={mhe_keys['replan']} is not valid; valid values: 0, 1")
        if mhe_keys and kind != "mhe":
            raise ValueError(f"{', '.join(mhe_keys)} need estimator=mhe")
        if kind == "mhe":
            kwargs["estimator"] = mhe_keys
        if kwargs.get("n", 1) <= 0 or kwargs.get("t_end", 1) <= 0:
            raise ValueError(f"n and t_end must be positive, got n={kwargs.get('n')}, t_end={kwargs.get('t_end')}")
        _threads(cfg)
        commit = git_commit()   # the code that ran, read before a long run
        r = receding_horizon(cfg, **kwargs, log=lambda *a: print(*a, file=sys.stderr))
    except (RecipeError, ValueError) as err:
        print(f"ks-torchrl mpc: {_one_line(err)}", file=sys.stderr)
        return 2
    r["command"] = "ks-torchrl mpc " + " ".join(args.overrides) + (" --json" if args.json else "")
    r["commit"] = commit
    if "estimate_error_at" in r:
        print("estimate RMS error (median, p90 over the starts) at t = " + ", ".join(
            f"{t[1:]}: {v['median']:.3f}, {v['p90']:.3f}" for t, v in r["estimate_error_at"].items()), file=sys.stderr)
    text = (f"target {r['target']}: {'output-feedback ' if 'estimator' in r else ''}MPC (horizon {r['horizon']:g}, {r['iters']} iterations a step, "
            f"{r['first_iters']} first): reached within {cfg.eval.success_within:g} from {r['within']}/{r['n']} starts, "
            f"{r['successes']}/{r['n']} held to t = {r['t_end']:g}; {r['seconds_per_control_step']:.2f} s per control "
            f"step for the batch, {r['wall_s']:.0f} s in all")
    _print(r, args.json, text)
    return 0


def _read_json(path: str, key: str = "") -> dict:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{key + '=' if key else ''}{path}: not a readable JSON reference ({err})") from None


def cmd_reference(args) -> int:
    """Per start, the best of several full-knowledge references (JSON files of ``optimal`` and ``mpc``)."""
    from .analysis.optimal import best_reference

    named, rest = _split_overrides(args.overrides, ("inputs", "within"))
    if rest or "inputs" not in named:
        raise SystemExit("reference takes inputs=<a.json,b.json,...> [within=20]")
    try:
        refs = {path: _read_json(path) for path in named["inputs"].split(",")}
        r = best_reference(refs, within=float(named.get("within", 20.0)))
    except ValueError as err:
        print(f"ks-torchrl reference: {_one_line(err)}", file=sys.stderr)
        return 2
    r["command"] = "ks-torchrl reference " + " ".join(args.overrides) + (" --json" if args.json else "")
    text = (f"target {r['target']}: best of {len(refs)} references per start: within from {r['within']}/{r['n']} "
            f"starts, reached from {r['reached']}/{r['n']} (" +
            ", ".join(f"{name}: {v['within']}" for name, v in r["references"].items()) + ")")
    _print(r, args.json, text)
    return 0


def cmd_sweep(args) -> int:
    """A grid of trainings on Ray Tune (:mod:`ks_torchrl.analysis.sweep`): one line per finished
    trial on stderr, the tables at the end; 143 after a SIGTERM (with the resume command)."""
    from .pipeline.config import RecipeError

    try:
        from .analysis import sweep
    except ImportError as err:
        print(f"ks-torchrl sweep: needs Ray Tune ({err}); pip install 'ks_torchrl[ray]'", file=sys.stderr)
        return 2
    log = lambda *a: print(*a, file=sys.stderr, flush=True)   # noqa: E731
    try:
        spec, resume = sweep.parse(args.overrides)
        result = sweep.run_sweep(spec, resume=resume, log=log)
    except (sweep.SweepError, RecipeError) as err:
        print(f"ks-torchrl sweep: {_one_line(err)}", file=sys.stderr)
        return 2
    if "resume" in result:
        print(f"ks-torchrl sweep: stopped by SIGTERM, {len(result['stopped'])} running trial(s) checkpointed; "
              f"resume with: {result['resume']}", file=sys.stderr)
        return sweep.EXIT_STOPPED
    _print(result, args.json, sweep.summary(result))
    return 1 if result["failed"] else 0


def cmd_report(args) -> int:
    """Seed tables from finished run folders, sweep folders and policies (:mod:`ks_torchrl.analysis.report`)."""
    from .analysis import report
    from .pipeline.checkpoint import CheckpointError

    named, paths = {}, []
    for item in args.paths:
        key, sep, value = item.partition("=")
        if sep and key in ("out", "by"):
            named[key] = value
        else:
            paths.append(item)
    if not paths:
        print("ks-torchrl report: name at least one run folder, sweep folder or policy", file=sys.stderr)
        return 2
    try:
        by = report.check_grouping(named.get("by", "configuration"))   # before any evaluation
        rows = report.collect(paths, log=lambda *a: print(*a, file=sys.stderr))
    except (report.ReportError, CheckpointError, ValueError) as err:
        print(f"ks-torchrl report: {_one_line(err)}", file=sys.stderr)
        return 2
    result = report.tables(rows, by=by)
    command = "ks-torchrl report " + " ".join(args.paths)
    if "out" in named:
        result["files"] = report.write_results(named["out"], result, command)
    _print(result, args.json, report.markdown(result, command))
    return 0


def _key_value_args(p) -> None:
    """The arguments of a command that takes ``key=value`` words and ``--json``."""
    p.add_argument("overrides", nargs="*")
    p.add_argument("--json", action="store_true")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ks-torchrl", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("solutions", help="invariant solutions E1-E3, TW1, TW2: energies, speeds, residuals, eigenvalues")
    p.add_argument("--regenerate", action="store_true", help="search them from scratch and rewrite the shipped file")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_solutions)

    p = sub.add_parser("lyapunov", help="leading Lyapunov exponents of the uncontrolled L = 22 system")
    p.add_argument("--n-exponents", type=int, default=4)
    p.add_argument("--t-end", type=float, default=2000.0, help="length of each run (time units)")
    p.add_argument("--trajectories", type=int, default=32, help="independent runs averaged")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scheme", default="sirk3")
    p.add_argument("--dt", type=float, default=0.05)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_lyapunov)

    p = sub.add_parser("bench", help="throughput measurements")
    p.add_argument("suite", nargs="?", default="all", help="solver | gradient | env | train | scaling | all")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench)

    train_help = "train a DDPG policy (recipe=E1|E2|E3|smoke key=value ... [resume=<run dir>])"
    p = sub.add_parser("train", help=train_help, description=train_help + "; see `ks-torchrl recipe <name> "
                       "[key=value ...]` for the resolved settings (the recipe with the same overrides)")
    p.add_argument("overrides", nargs="*", metavar="recipe=<name> | key=value")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_train)

    recipe_help = ("print the resolved recipe that `ks-torchrl train` would use: "
                   "ks-torchrl recipe <name> [key=value ...] (YAML; JSON with --json)")
    convert_help = ("rewrite training checkpoints written before ks_torchrl stored only plain types, so that they "
                    "resume (read without running code; the original kept as <file>.before-convert)")
    p = sub.add_parser("convert", help=convert_help, description=convert_help)
    p.add_argument("paths", nargs="+", help="checkpoint files (checkpoints/latest.pt of a run folder)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_convert)

    p = sub.add_parser("recipe", help=recipe_help, description=recipe_help)
    p.add_argument("overrides", nargs="*", metavar="<name> | key=value")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_recipe)

    eval_help = ("evaluate a policy: checkpoint=<path> [target=E2] [n=128] [t_end=100] "
                 "[bank=evaluation|validation|fresh | starts=<states.npy>] [save_starts=<file.npy>]")
    p = sub.add_parser("evaluate", help=eval_help, description=eval_help + "; starts= runs the same protocol from "
                       "the rows of an (n, N) array (N = 64 grid values; n defaults to all rows), save_starts= "
                       "writes the (n, N) float64 starts a run used")
    _key_value_args(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("optimal", help="open-loop optimal control from the evaluation starts, through the "
                       "differentiable solver: target=E1|E2|E3 [n=15] [horizon=20] [iters=400] [lr=0.05] "
                       "[warm_start=E2|<policy.pt>|lqr|lqg] [objective=log_distance|soft_time] [tau=0.25] "
                       "[bank=evaluation|validation|fresh] [recipe key=value ...]")
    _key_value_args(p)
    p.set_defaults(func=cmd_optimal)

    p = sub.add_parser("mpc", help="full-state receding-horizon control (MPC) from the evaluation starts, through "
                       "the differentiable solver (a reference; uses the model): target=E1|E2|E3 [n=128] [horizon=20] "
                       "[iters=5] [first_iters=400] [t_end=25] [lr=0.05] [objective=soft_time|log_distance]; estimator=mhe "
                       "[window=5] [mhe_iters=30] [mhe_lr=0.02] [candidates=256] [replan=1]: on the state estimated from the sensors "
                       "alone (output feedback)")
    _key_value_args(p)
    p.set_defaults(func=cmd_mpc)

    p = sub.add_parser("reference", help="per start, the best of full-knowledge references: "
                       "inputs=<optimal.json,mpc.json,...> [within=20]")
    _key_value_args(p)
    p.set_defaults(func=cmd_reference)

    sweep_help = ("a grid of trainings as Ray Tune trials: recipe=E1,E3 seeds=0,1,2 [key=v1,v2 ...] [threads=1] "
                  "[max_concurrent=<cores/threads>] [max_failures=2] [address=auto] [name=sweep] [run_dir=runs] | "
                  "resume=<sweep dir>")
    p = sub.add_parser("sweep", help=sweep_help, description=sweep_help + "; each trial is a `ks-torchrl train` run "
                       "in <run_dir>/<name>/trials/<trial>; the tables go to results.csv, .json, .md")
    _key_value_args(p)
    p.set_defaults(func=cmd_sweep)

    report_help = ("seed tables (per run and per configuration: mean, min-max over seeds) from finished run "
                   "folders, sweep folders or policy files: <path> ... [by=configuration|recipe|target] [out=<dir>]")
    p = sub.add_parser("report", help=report_help, description=report_help)
    p.add_argument("paths", nargs="*", metavar="<run dir | sweep dir | policy> | by=<grouping> | out=<dir>")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("figures", help="the paper's figures and the LQR/LQG comparison: target=E1|E2|E3|all "
                                       "[experiments=a,b] [n=15] [t_end=100] [out=runs/figures] [E2=<policy.pt>]")
    _key_value_args(p)
    p.set_defaults(func=cmd_figures)
    return parser


def _quiet_torchrl() -> None:
    """TorchRL logs at INFO level to stdout; keep stdout for results (one JSON document with --json)."""
    import logging
    import os

    os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")
    import torchrl  # noqa: F401  (configures its logger on import)

    for handler in logging.getLogger("torchrl").handlers:
        if type(handler) is logging.StreamHandler and handler.stream in (sys.stdout, sys.__stdout__):
            handler.setStream(sys.__stderr__)


def _quiet_startup() -> None:
    """Silence two start-up messages that say nothing about the run, each at its source:

    * tensordict reads ``torch._dynamo.config.inline_inbuilt_nn_modules`` while a compiled loss is
      traced, and torch answers with a FutureWarning that the flag is deprecated (it is always on);
    * ``torch.utils.cpp_extension``, imported by the compiler, logs "No CUDA runtime is found, using
      CUDA_HOME=..." on a CPU-only machine where a CUDA toolkit is installed.

    Every other warning and log line is kept.
    """
    import logging
    import warnings

    warnings.filterwarnings("ignore", message=r"torch\._dynamo\.config\.inline_inbuilt_nn_modules is deprecated",
                            category=FutureWarning)
    logger = logging.getLogger("torch.utils.cpp_extension")
    if not any(isinstance(f, _NoCudaRuntimeFilter) for f in logger.filters):
        logger.addFilter(_NoCudaRuntimeFilter())


class _NoCudaRuntimeFilter:
    """Drops ``torch.utils.cpp_extension``'s "No CUDA runtime is found" record (see :func:`_quiet_startup`)."""

    def filter(self, record) -> bool:
        return not str(record.msg).startswith("No CUDA runtime is found")


def main(argv=None) -> int:
    from .pipeline.faults import die_with_parent

    die_with_parent()   # a training started by a sweep's trial ends with its Ray worker
    _quiet_startup()
    _quiet_torchrl()
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "bench":
        from .analysis import bench
        if args.suite != "all" and args.suite not in bench.SUITES:
            parser.error(f"unknown bench suite {args.suite!r}; valid: all, {', '.join(bench.SUITES)}")
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
