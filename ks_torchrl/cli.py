"""Command line: ``ks-torchrl <command> [options]``; every command that reports numbers takes ``--json``."""
from __future__ import annotations

import argparse
import json
import sys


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


def cmd_train(args) -> int:
    from .pipeline.checkpoint import CheckpointError
    from .pipeline.config import RecipeError
    from .pipeline.train import train

    named, rest = _split_overrides(args.overrides)
    try:
        result = train(named.get("recipe", "E2"), rest, log=lambda *a: print(*a, file=sys.stderr))
    except (RecipeError, CheckpointError) as err:
        print(f"ks-torchrl train: {err}", file=sys.stderr)
        return 2
    _print(result, args.json, _eval_text(result))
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


def cmd_evaluate(args) -> int:
    from .pipeline.checkpoint import CheckpointError
    from .envs.make import bank_seed_of
    from .pipeline.evaluate import evaluate_policy, load_policy

    named, rest = _split_overrides(args.overrides, ("checkpoint", "target", "n", "t_end", "bank"))
    if rest:
        raise SystemExit(f"unknown arguments {rest}; evaluate takes checkpoint=, target=, n=, t_end=, bank=")
    if "checkpoint" not in named:
        raise SystemExit("evaluate needs checkpoint=<policy.pt, checkpoints/latest.pt, or E1|E2|E3 for a shipped policy>")
    try:
        n = _number(named, "n", int)
        n = DEFAULT_EVAL_N if n is None else n
        t_end = _number(named, "t_end", float)
        bank = named.get("bank", "evaluation")
        seed = bank_seed_of(bank)
        cfg, actor, _ = load_policy(named["checkpoint"], named.get("target"))
        result = {**evaluate_policy(cfg, actor, n=n, t_end=t_end, bank_seed=seed), "bank": bank}
    except (CheckpointError, ValueError) as err:
        print(f"ks-torchrl evaluate: {err}", file=sys.stderr)
        return 2
    _print(result, args.json, _eval_text(result))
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
    from .pipeline.checkpoint import CheckpointError, git_commit
    from .pipeline.config import RecipeError, load_config
    from .analysis.optimal import closed_loop_actions, open_loop_optimal, per_start_ratios

    valid = {"target", "recipe", "n", "horizon", "iters", "lr", "warm_start", "objective", "tau"}
    named, rest = _split_overrides(args.overrides, valid)   # the rest: recipe overrides (env.action_bound=1)
    try:
        cfg = load_config(named.get("recipe", named.get("target", "E2")),
                          ([f"env.target={named['target']}"] if "target" in named else []) + rest)
    except RecipeError as err:
        print(f"ks-torchrl optimal: {err}", file=sys.stderr)
        return 2
    try:
        n, horizon = _number(named, "n", int), _number(named, "horizon", float)
        n, horizon = 15 if n is None else n, 20.0 if horizon is None else horizon
        controller = _warm_start_controller(cfg, named["warm_start"]) if "warm_start" in named else None
        warm = closed_loop_actions(controller[0], controller[1], n, horizon)["action"] if controller else None
        r = open_loop_optimal(cfg, n=n, horizon=horizon, iters=int(named.get("iters", 400)),
                              lr=float(named.get("lr", 0.05)), warm_start=warm,
                              objective=named.get("objective", "log_distance"), tau=float(named.get("tau", 0.25)),
                              log=lambda *a: print(*a, file=sys.stderr))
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
    r["commit"] = git_commit()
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
    return 0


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
    p.add_argument("suite", nargs="?", default="all", help="solver | env | train | scaling | all")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("train", help="train a DDPG policy (recipe=E1|E2|E3|smoke key=value ... [resume=<run dir>])")
    p.add_argument("overrides", nargs="*")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="evaluate a policy: checkpoint=<path> [target=E2] [n=128] [t_end=100] "
                       "[bank=evaluation|validation|fresh]")
    p.add_argument("overrides", nargs="*")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("optimal", help="open-loop optimal control from the evaluation starts, through the "
                       "differentiable solver: target=E1|E2|E3 [n=15] [horizon=20] [iters=400] [lr=0.05] "
                       "[warm_start=E2|<policy.pt>|lqr|lqg] [objective=log_distance|soft_time] [tau=0.25] "
                       "[recipe key=value ...]")
    p.add_argument("overrides", nargs="*")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_optimal)

    p = sub.add_parser("figures", help="the paper's figures and the LQR/LQG comparison: target=E1|E2|E3|all "
                                       "[experiments=a,b] [n=15] [t_end=100] [out=runs/figures] [E2=<policy.pt>]")
    p.add_argument("overrides", nargs="*")
    p.add_argument("--json", action="store_true")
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


def main(argv=None) -> int:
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
