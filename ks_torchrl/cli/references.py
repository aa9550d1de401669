"""References: through the differentiable solver (``optimal``, ``mpc``), feedback laws (``feedback``),
and their per-start best (``reference``)."""
from dataclasses import MISSING, dataclass

from .evaluate import read_json
from .options import Call, Command, OptionError, log, option


def _threads(cfg) -> None:
    """The recipe's ``threads`` (``threads=1`` beside another job: oversubscribed cores slow torch's
    parallel kernels several times over)."""
    import torch

    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)


@dataclass
class _OnARecipe(Command):
    """The options of a reference computed on a recipe's plant; the other words override the recipe."""

    rest = "key=value overrides of the recipe (env.action_bound=1, ...)"
    target: str | None = option(None, "the target: E1, E2 or E3 (default: the recipe's)", metavar="E1|E2|E3")
    recipe: str | None = option(None, "the recipe of the plant (default: the target's, else E2)", metavar="name")

    def config(self, overrides: list):
        """The recipe: ``recipe`` (default: the target's), its target set to ``target``, then the overrides.
        A reference trains nothing, so the recipe's stages are set aside (``stages=[ddpg]``): the
        checks of a model-based training stage (no sensor noise or delay in the distill and apg
        stages) do not stand before the reference's own."""
        from ..pipeline.config import load_config

        name = self.recipe if self.recipe is not None else self.target if self.target is not None else "E2"
        target = [f"env.target={self.target}"] if self.target is not None else []
        return load_config(name, ["stages=[ddpg]", *target, *overrides])


@dataclass
class Optimal(_OnARecipe):
    """open-loop optimal control from the evaluation starts, through the differentiable solver"""

    name = "optimal"
    n: int = option(15, "starts")
    horizon: float = option(20.0, "time units optimised from each start")
    iters: int = option(400, "optimiser iterations")
    lr: float = option(0.05, "the optimiser's learning rate")
    warm_start: str | None = option(None, "a controller whose actions are the first iterate: a policy file, a "
                                    "shipped policy's name (E2, ...), lqr[:<weight>], lqg or proportional:<gain> (default: none)",
                                    metavar="policy")
    objective: str = option("log_distance", "what is minimised: log_distance or soft_time")
    tau: float = option(0.25, "the temperature of soft_time")
    bank: str = option("evaluation", "the attractor bank of the starts: evaluation, validation or fresh")

    def run(self, call: Call) -> int:
        from ..analysis.optimal import closed_loop_actions, open_loop_optimal
        from ..envs.make import bank_seed_of
        from ..pipeline.checkpoint import CheckpointError, git_commit
        from ..pipeline.config import RecipeError
        from ..pipeline.faults import StopRequest

        try:
            cfg = self.config(call.rest)
            bank_seed = bank_seed_of(self.bank)
            if self.bank != "evaluation" and self.warm_start is not None:
                raise ValueError(f"warm_start= runs on the evaluation bank; bank={self.bank} takes the zero start only")
            controller = warm = None
            if self.warm_start is not None:
                from ..analysis.warm_start import warm_start_controller

                controller = warm_start_controller(cfg, self.warm_start)
                warm = closed_loop_actions(controller[0], controller[1], self.n, self.horizon)["action"]
            _threads(cfg)
            commit = git_commit()   # the code that ran, read before a long run
            with StopRequest() as stop:   # SIGTERM/SIGINT: the iterations stop, the best so far is reported
                r = open_loop_optimal(cfg, n=self.n, horizon=self.horizon, iters=self.iters, lr=self.lr,
                                      warm_start=warm, objective=self.objective, tau=self.tau, log=log, stop=stop,
                                      bank_seed=bank_seed)
                r["bank"] = self.bank
        except (RecipeError, ValueError, CheckpointError) as err:
            return call.fail(err)
        if controller is not None:   # the controller's own (held) times on the same starts, and the ratios
            from ..analysis.warm_start import against_controller

            r["controller"] = against_controller(controller, self.warm_start, self.n, r)
        r["command"], r["commit"] = call.line(), commit
        call.done(r, self._text(r, cfg))
        if r.get("interrupted"):
            call.fail(f"stopped by {r['interrupted']} after {r['iters_done']} of {r['iters']} iterations; "
                      "the result above is the best so far")
            return 128 + stop.signum
        return 0

    @staticmethod
    def _text(r: dict, cfg) -> str:
        times = ", ".join("-" if t is None else f"{t:.2f}" for t in r["time_to_target"])
        text = (f"target {r['target']}: open-loop optimum over {r['horizon']:g} time units ({r['iters']} iterations, "
                f"{r['wall_s']:.0f} s): d < {cfg.eval.success_distance} within {cfg.eval.success_within:g} from "
                f"{r['within']}/{r['n']} starts, reached from {r['reached']}/{r['n']}\n  first times: {times}\n"
                f"  final distance median {sorted(r['final_distance'])[r['n'] // 2]:.3f}")
        if "controller" in r:
            c = r["controller"]
            med = "-" if c["ratio_median"] is None else f"{c['ratio_median']:.2f}"
            p90 = "-" if c["ratio_p90"] is None else f"{c['ratio_p90']:.2f}"
            text += (f"\n  {c['name']}: {c['successes']}/{r['n']} within {cfg.eval.success_within:g}; time / "
                     f"reference median {med}, 90th percentile {p90} over {c['both_reached']} starts reached by both")
        return text


#: The options of ``mpc estimator=mhe``, by the names of receding_horizon's ``estimator`` dict.
_MHE_KEYS = {"window": "window", "mhe_iters": "iters", "mhe_lr": "lr", "candidates": "candidates",
             "replan": "replan"}


@dataclass
class Mpc(_OnARecipe):
    """full-state receding-horizon control (MPC) from the evaluation starts, through the differentiable solver

    A closed-loop reference that uses the model; estimator=mhe runs it on the state estimated from
    the sensors alone (output feedback).
    """

    name = "mpc"
    n: int = option(128, "starts")
    horizon: float = option(20.0, "time units of each plan")
    iters: int = option(5, "optimiser iterations of each control step's plan")
    first_iters: int = option(400, "optimiser iterations of the first plan")
    t_end: float = option(25.0, "time units from each start")
    lr: float = option(0.05, "the optimiser's learning rate")
    objective: str = option("soft_time", "what each plan minimises: soft_time or log_distance")
    tau: float = option(0.25, "the temperature of soft_time")
    estimator: str = option("none", "none: the full state; mhe: the state estimated by moving-horizon "
                            "estimation from the sensors", choices=("none", "mhe"))
    window: float | None = option(None, "mhe: time units of sensor readings in the window (default: 5)",
                                  metavar="float")
    mhe_iters: int | None = option(None, "mhe: optimiser iterations a control step (default: 30)", metavar="int")
    mhe_lr: float | None = option(None, "mhe: the estimator's learning rate (default: 0.02)", metavar="float")
    candidates: int | None = option(None, "mhe: starts of the training sampler tracked while the window fills "
                                    "(default: 256)", metavar="int")
    replan: int | None = option(None, "mhe: 1 re-optimises the plan at length once the window is full "
                                "(default: 1)", metavar="0|1", choices=(0, 1))

    def run(self, call: Call) -> int:
        from ..analysis.optimal import receding_horizon
        from ..pipeline.checkpoint import git_commit
        from ..pipeline.config import RecipeError

        mhe = {key: getattr(self, name) for name, key in _MHE_KEYS.items() if getattr(self, name) is not None}
        try:
            if mhe and self.estimator != "mhe":
                raise OptionError(f"{', '.join(n for n in _MHE_KEYS if getattr(self, n) is not None)} "
                                  "need estimator=mhe")
            if self.n <= 0 or self.t_end <= 0:
                raise OptionError(f"n and t_end must be positive, got n={self.n}, t_end={self.t_end}")
            cfg = self.config(call.rest)
            _threads(cfg)
            commit = git_commit()   # the code that ran, read before a long run
            r = receding_horizon(cfg, n=self.n, horizon=self.horizon, iters=self.iters, first_iters=self.first_iters,
                                 t_end=self.t_end, lr=self.lr, objective=self.objective, tau=self.tau,
                                 log=log, **({"estimator": mhe} if self.estimator == "mhe" else {}))
        except (RecipeError, ValueError) as err:
            return call.fail(err)
        r["command"], r["commit"] = call.line(), commit
        if "estimate_error_at" in r:
            log("estimate RMS error (median, p90 over the starts) at t = " + ", ".join(
                f"{t[1:]}: {v['median']:.3f}, {v['p90']:.3f}" for t, v in r["estimate_error_at"].items()))
        text = (f"target {r['target']}: {'output-feedback ' if 'estimator' in r else ''}MPC (horizon "
                f"{r['horizon']:g}, {r['iters']} iterations a step, {r['first_iters']} first): reached within "
                f"{cfg.eval.success_within:g} from {r['within']}/{r['n']} starts, {r['successes']}/{r['n']} held "
                f"to t = {r['t_end']:g}; {r['seconds_per_control_step']:.2f} s per control step for the batch, "
                f"{r['wall_s']:.0f} s in all")
        return call.done(r, text)


@dataclass
class Feedback(_OnARecipe):
    """a feedback law (proportional, LQR, LQG or none) from the evaluation starts, as a reference

    The model-free local reference (proportional: each actuator against its own sensor) and the
    linear ones at the recipe's size; with several values, the law's parameter is tuned on the
    validation bank and scored on the evaluation starts. Its JSON is one of ``reference``'s inputs.
    """

    name = "feedback"
    law: str = option("proportional", "the law", choices=("proportional", "lqr", "lqg", "none"))
    n: int = option(128, "starts")
    values: str = option("1", "proportional: its gains; lqr, lqg: their action weights; comma-separated "
                         "(several: tuned on the validation bank)", metavar="v1,v2,...")
    tune_n: int | None = option(None, "validation starts of the tuning (default: the recipe's eval.validation_n)",
                                metavar="int")
    t_end: float | None = option(None, "time units from each start (default: the recipe's eval.t_end)",
                                 metavar="float")

    def run(self, call: Call) -> int:
        from ..analysis.experiments import FEEDBACK_LAWS, feedback_reference
        from ..pipeline.checkpoint import git_commit
        from ..pipeline.config import RecipeError

        try:
            try:
                values = [float(v) for v in self.values.split(",")]
            except ValueError:
                raise OptionError(f"values={self.values!r}: comma-separated numbers expected") from None
            if self.n <= 0:
                raise OptionError(f"n must be positive, got n={self.n}")
            cfg = self.config(call.rest)
            _threads(cfg)
            commit = git_commit()
            r = feedback_reference(cfg, self.law, n=self.n, values=values, tune_n=self.tune_n, t_end=self.t_end,
                                   log=log)
        except (RecipeError, ValueError) as err:
            return call.fail(err)
        r["command"], r["commit"] = call.line(), commit
        param = FEEDBACK_LAWS[self.law]
        chosen = f" ({param} {r[param]:g}{', tuned' if r['tuning'] else ''})" if param else ""
        text = (f"target {r['target']}: {self.law}{chosen}: {r['successes']}/{r['n']} held within "
                f"{cfg.eval.success_within:g}, reached from {r['reached']}/{r['n']}; mean final distance "
                f"{r['final_distance_mean']:.3g}, actuation energy {r['actuation_energy']:.3g}")
        return call.done(r, text)


@dataclass
class Reference(Command):
    """per start, the best of several full-knowledge references (JSON files of optimal and mpc)"""

    name = "reference"
    inputs: str = option(MISSING, "the reference JSON files, comma-separated", metavar="a.json,b.json,...")
    within: float = option(20.0, "the time within which a start counts as reached in time")

    def run(self, call: Call) -> int:
        from ..analysis.optimal import best_reference

        try:
            refs = {path: read_json(path) for path in self.inputs.split(",")}
            r = best_reference(refs, within=self.within)
        except ValueError as err:
            return call.fail(err)
        r["command"] = call.line()
        text = (f"target {r['target']}: best of {len(refs)} references per start: within from {r['within']}/{r['n']} "
                f"starts, reached from {r['reached']}/{r['n']} (" +
                ", ".join(f"{name}: {v['within']}" for name, v in r["references"].items()) + ")")
        return call.done(r, text)
