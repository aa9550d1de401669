"""Policies on the evaluation protocol and the paper's figures: ``evaluate``, ``figures``."""
import json
from dataclasses import MISSING, dataclass
from pathlib import Path

from .options import Call, Command, log, option

#: Starts of ``ks-torchrl evaluate`` when ``n`` is not given (a shipped policy's recipe may say 15).
DEFAULT_EVAL_N = 128


def eval_text(r: dict) -> str:
    """The line of an evaluation's result (``evaluate``, ``train``)."""
    times = [t for t in r["time_to_target"] if t is not None]
    worst = f"{max(times):.1f}" if times else "-"
    median = f"{sorted(times)[len(times) // 2]:.1f}" if times else "-"
    ci = r.get("success_rate_ci95")
    ci = f" [95 % CI {100 * ci[0]:.0f}-{100 * ci[1]:.0f} %]" if ci else ""
    # a box's flow figures (pipeline.evaluate.plane_figures)
    flow = (f"; mean D/D_lam {r['dissipation_ratio']:.3f}, actuation power {r['actuation_power']:.3g}"
            if "dissipation_ratio" in r else "")
    return (f"target {r['target']}: {r['successes']}/{r['n']} successes{ci} over {r['t_end']:.0f} time units; "
            f"{r.get('reached', len(times))}/{r['n']} reached and held; "
            f"time to target median {median}, worst {worst}; mean final distance "
            f"{sum(r['final_distance']) / r['n']:.3f}; mean |a| {r['mean_action_norm']:.3f}{flow}")


def read_json(path: str, key: str = "") -> dict:
    """A reference JSON file (of ``optimal``, ``mpc``, ``reference``); a ValueError naming it."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{key + '=' if key else ''}{path}: not a readable JSON reference ({err})") from None


@dataclass
class Evaluate(Command):
    """a policy on the evaluation protocol, with the 95 % Wilson interval of its success rate"""

    name = "evaluate"
    checkpoint: str = option(MISSING, "the policy: a policy.pt, a run's checkpoints/ddpg.pt, or a shipped "
                             "policy's name (E1, E2, E3, E2_std, seeds/E1_1, ...)",
                             metavar="policy.pt, checkpoints/ddpg.pt, or E1|E2|E3 for a shipped policy")
    target: str | None = option(None, "the target to reach (default: the policy's)", metavar="E1|E2|E3")
    n: int | None = option(None, f"starts (default: {DEFAULT_EVAL_N}; every row of starts=)", metavar="int")
    t_end: float | None = option(None, "time units from each start (default: the recipe's eval.t_end)",
                                 metavar="float")
    bank: str | None = option(None, "the attractor bank the starts are drawn from: evaluation, validation or "
                              "fresh (default: evaluation)", metavar="bank")
    starts: str | None = option(None, "the rows of an (n, N) array (N grid values a start) as the starts, "
                                "in order", metavar="states.npy")
    save_starts: str | None = option(None, "writes the (n, N) float64 starts the run used", metavar="file.npy")
    plant: str | None = option(None, "runs the policy on another recipe's plant (its env section; a local policy "
                               "at another size)", metavar="recipe")
    reference: str | None = option(None, "compares start by start with a reference of the same starts (a JSON of "
                                   "ks-torchrl optimal, mpc or reference)", metavar="ref.json")

    def run(self, call: Call) -> int:
        from ..envs.make import bank_seed_of
        from ..pipeline.checkpoint import CheckpointError
        from ..pipeline.evaluate import evaluate_policy, load_policy
        from ..pipeline.starts import check_writable, read_starts, save_starts, state_size

        try:
            if self.starts is not None and self.bank is not None:
                raise ValueError(f"starts={self.starts} and bank={self.bank} both name the starts; give one")
            bank = "evaluation" if self.bank is None else self.bank
            seed = bank_seed_of(bank)
            cfg, actor, _ = load_policy(self.checkpoint, self.target, self.plant)
            initial, n = None, self.n
            if self.starts is not None:   # the user's states, in order (n: all of them by default)
                initial = read_starts(self.starts, state_size(cfg))
                n = len(initial) if n is None else n
            n = DEFAULT_EVAL_N if n is None else n
            if self.save_starts is not None:
                check_writable(self.save_starts)
            result = evaluate_policy(cfg, actor, n=n, t_end=self.t_end, bank_seed=None if initial is not None else seed,
                                     initial=initial, return_starts=self.save_starts is not None)
            if self.save_starts is not None:
                save_starts(self.save_starts, result.pop("starts"))
                result["save_starts"] = self.save_starts
            result = {**result, **({"starts": self.starts} if initial is not None else {"bank": bank})}
            if self.reference is not None:   # start by start against a full-knowledge reference of the same starts
                from ..analysis.optimal import against_reference

                result["reference"] = {"file": self.reference,
                                       **against_reference(result, read_json(self.reference, "reference"),
                                                           within=cfg.eval.success_within)}
        except (CheckpointError, ValueError) as err:
            return call.fail(err)
        text = eval_text(result)
        if "reference" in result:
            r = result["reference"]
            ratio = "-" if r["ratio_median"] is None else f"{r['ratio_median']:.2f} (p90 {r['ratio_p90']:.2f})"
            text += (f"\nagainst {r['file']}: {r['within']} within against the reference's {r['reference_within']} "
                     f"(80 %: {r['bar_80']}); per-start time ratio median {ratio} over {r['both_reached']} starts")
        return call.done(result, text)


@dataclass
class Figures(Command):
    """the paper's figures and the LQR/LQG comparison, as PNGs with summary.json and summary.csv"""

    name = "figures"
    target: str = option("E2", "the target of the per-target experiments: E1, E2, E3, all, burgers, or L200 (the local "
                         "policy on its plant and on L500's, beside the uncontrolled field)")
    out: str = option("runs/figures", "the folder of the figures")
    experiments: str | None = option(None, "the experiments to run, comma-separated (default: all of "
                                     "ks_torchrl.analysis.figures.EXPERIMENTS)", metavar="a,b")
    n: int = option(15, "starts of the closed-loop experiments")
    t_end: float = option(100.0, "time units from each start")
    t_uncontrolled: float = option(3000.0, "time units of the uncontrolled run")
    E1: str | None = option(None, "the policy of E1 (default: the shipped one)", metavar="policy.pt")
    E2: str | None = option(None, "the policy of E2 (default: the shipped one)", metavar="policy.pt")
    E3: str | None = option(None, "the policy of E3 (default: the shipped one)", metavar="policy.pt")
    burgers: str | None = option(None, "the policy of Burgers (default: the shipped one)", metavar="policy.pt")
    ecdf_n: int = option(128, "starts of the time-to-target ECDF (DDPG, LQR, LQG)")
    references: str = option("docs/optimal", "the folder of the full-knowledge references of the ECDF")

    def run(self, call: Call) -> int:
        from ..analysis.figures import EXPERIMENTS, format_summary, make_figures

        experiments = self.experiments.split(",") if self.experiments is not None else EXPERIMENTS
        policies = {t: getattr(self, t) for t in ("E1", "E2", "E3", "burgers") if getattr(self, t) is not None}
        try:
            result = make_figures(target=self.target, out=self.out, experiments=experiments, n=self.n,
                                  t_end=self.t_end, t_uncontrolled=self.t_uncontrolled, policies=policies,
                                  ecdf_n=self.ecdf_n, references=self.references, log=log)
        except ValueError as err:
            return call.fail(err)
        text = "\n".join([f"wrote {path}" for path in result["written"].values()]
                         + ([format_summary(result["summary"]["rows"])] if result["summary"]["rows"] else []))
        return call.done(result, text)


@dataclass
class Readout(Command):
    """what a policy's input knows of the state: a linear readout from the sensor window to the state,
    fitted on validation-bank closed loops, its median RMS error on evaluation-bank ones, beside the
    moving-horizon estimator's"""

    name = "readout"
    policy: str = option("E1", "the policy whose closed loops are read: a policy.pt or a shipped name",
                         metavar="E1|policy.pt")
    frames: str = option("8,16,32", "window lengths (sensor readings) of the readouts, comma-separated",
                         metavar="8,16,32")
    fit_n: int = option(256, "validation-bank starts the readouts are fitted on")
    n: int = option(128, "evaluation-bank starts they are scored on")
    mhe_n: int = option(16, "of those, starts the moving-horizon estimator runs on (0: none)")
    ridge: float = option(1e-6, "the ridge penalty, relative to the mean diagonal of the normal matrix")

    def run(self, call: Call) -> int:
        from ..analysis.readout import readout
        from ..pipeline.checkpoint import CheckpointError

        try:
            frames = [int(k) for k in self.frames.split(",")]
        except ValueError:
            return call.fail(ValueError(f"frames={self.frames!r}: give comma-separated window lengths, e.g. 8,16,32"))
        try:
            result = readout(self.policy, frames=frames, fit_n=self.fit_n, n=self.n, mhe_n=self.mhe_n,
                             ridge=self.ridge, log=log)
        except (CheckpointError, ValueError) as err:
            return call.fail(err)
        rows = [(f"{k} readings", v) for k, v in result["window"].items()]
        rows += [(f"memory ({result['memory']['size']})", result["memory"])] if "memory" in result else []
        rows += [("estimator", result["mhe"])] if "mhe" in result else []
        times = [key for key in rows[0][1] if key[0] == "t" and key[1:2].isdigit()]
        text = "\n".join([f"{result['target']} ({result['policy']}): median RMS state error at "
                          + ", ".join(f"t = {t[1:]}" for t in times)]
                         + [f"  {name}: " + ", ".join(f"{v[t]['median']:.3f}" for t in times) for name, v in rows])
        return call.done(result, text)
