"""Figures and tables of the paper's results section, with the LQR/LQG baselines (``ks-torchrl figures``).

:func:`make_figures` runs the experiments of :mod:`ks_torchrl.analysis.experiments` and writes, under
``out``, PNG figures and ``summary.json`` / ``summary.csv``. Signed fields use the diverging
``RdBu_r`` colour map centred at 0; times are in the KS time unit.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import experiments as X  # noqa: E402
from ..pipeline.evaluate import wilson_interval  # noqa: E402
from ..solver import solutions  # noqa: E402

EXPERIMENTS = ("uncontrolled", "closed_loop", "transitions", "robustness", "baselines", "noise_delay", "time_ecdf",
               "summary")
TRANSITIONS = (("E3", "E1"), ("E1", "E2"), ("E2", "E3"))
MARKERS = {"E0": "o", "E1": "s", "E2": "D", "E3": "^", "TW1": "v", "TW2": "P"}
#: ``figures target=<a shipped local policy>``: the other plants it runs on (None: its own)
SIZE_PLANTS = {"L200": (None, "L500")}
COLOURS = {"ddpg": "C0", "lqr": "C1", "lqg": "C2", "none": "0.4", "reference": "k"}


def _spacetime(ax, time, x, state, t_on=None, title="", vmax=None):
    vmax = vmax or float(np.abs(state).max()) or 1.0
    im = ax.pcolormesh(time, x, state.T, cmap="RdBu_r", vmin=-vmax, vmax=vmax, shading="auto", rasterized=True)
    if t_on:
        ax.axvline(t_on, color="k", lw=1, ls="--")
    ax.set(xlabel="t", ylabel="x", title=title)
    return im


def _mark_solutions(ax):
    """E0..TW2 as points in the 3D phase space (their moduli are constant)."""
    sols = solutions.load()
    for name in X.PHASE_SPACE_NAMES:
        f = X.fourier_moduli(sols[name][0])
        ax.scatter(f[0], f[1], f[2], marker=MARKERS[name], s=60, color="k", zorder=5, label=name, edgecolor="w")


def _light_and_mean(ax, time, rows, colour, label):
    for row in rows:
        ax.plot(time, row, color=colour, alpha=0.2, lw=0.7)
    ax.plot(time, rows.mean(0), color=colour, lw=2, label=label)


def _save(fig, path: Path) -> str:
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def fig_uncontrolled(data, out: Path, window: float = 300.0) -> str:
    fig = plt.figure(figsize=(13, 8))
    ax = fig.add_subplot(2, 2, (1, 2))
    show = data["time"] <= window
    im = _spacetime(ax, data["time"][show], data["x"], data["state"][show],
                    title=f"uncontrolled KS from E0 + 1e-4 noise (first {window:g} of {data['time'][-1]:g} time units)")
    fig.colorbar(im, ax=ax, label="v")
    ax = fig.add_subplot(2, 2, 3, projection="3d")
    _phase3d(ax, data["fourier"], lw=0.3)
    _mark_solutions(ax)
    ax.set_title("phase space, whole run")
    ax.legend(fontsize=8, loc="upper left")
    ax = fig.add_subplot(2, 2, 4)
    for name, v in data["solutions"].items():
        ax.plot(data["x"], v, label=name, marker=MARKERS[name], markevery=8, ms=4)
    ax.set(xlabel="x", ylabel="v", title="invariant solutions (shipped phase)")
    ax.legend(fontsize=8, ncol=3)
    return _save(fig, out / "uncontrolled.png")


def fig_closed_loop(res, out: Path, n_spacetime: int = 3, name: str | None = None) -> str:
    target, t_on = res["target"], res["t_on"]
    name = name or target
    fig = plt.figure(figsize=(16, 9), layout="constrained")
    vmax = float(np.abs(res["state"][:n_spacetime]).max())
    for i in range(min(n_spacetime, len(res["state"]))):
        ax = fig.add_subplot(2, 3, i + 1)
        im = _spacetime(ax, res["time"], _x(res), res["state"][i], t_on,
                        f"experiment {i + 1}: control on at t = {t_on:g}", vmax=vmax)
    fig.colorbar(im, ax=ax, label="v")
    ax = fig.add_subplot(2, 3, 4, projection="3d")
    for f in res["fourier"]:
        _phase3d(ax, f)
    if res.get("system", "ks") == "ks":
        _mark_solutions(ax)
        ax.legend(fontsize=7, loc="upper left")
    ax.set_title(f"phase space, {len(res['fourier'])} experiments")
    ax = fig.add_subplot(2, 3, 5)
    _light_and_mean(ax, res["time"], res["distance"], "C0", "mean")
    ax.axvline(t_on, color="k", ls="--", lw=1)
    ax.axhline(0.1, color="r", ls=":", lw=1, label="success threshold 0.1")
    ax.set(yscale="log", xlabel="t", ylabel=f"RMS distance to {target}", title="distance to the target")
    ax.legend(fontsize=8)
    if "value" in res:
        ax = fig.add_subplot(2, 3, 6)
        _light_and_mean(ax, res["time"][:-1], res["value"], "C3", "mean")
        ax.axvline(t_on, color="k", ls="--", lw=1)
        ax.set(xlabel="t", ylabel="Q(o, π(o))", title="critic's value of the policy's action")
    s = res["summary"]
    fig.suptitle(f"π_{target}: {s['successes']}/{s['n']} reach d < 0.1 within 20 time units of the switch-on and stay")
    return _save(fig, out / f"closed_loop_{name}.png")


def _phase3d(ax, f, alpha=0.5, lw=0.6):
    ax.plot(f[:, 0], f[:, 1], f[:, 2], alpha=alpha, lw=lw)
    ax.set(xlabel=r"$\hat e_1$", ylabel=r"$\hat e_2$", zlabel=r"$\hat e_3$")


def _x(res) -> np.ndarray:
    return np.asarray(res["x"])


def fig_at_size(results, out: Path, name: str) -> str:
    """One row per plant of :func:`~ks_torchrl.analysis.experiments.at_size`: the field
    uncontrolled and under the policy from the same start, space-time, and both RMS distances."""
    fig, axes = plt.subplots(len(results), 3, figsize=(17, 3.6 * len(results)), squeeze=False,
                             gridspec_kw={"width_ratios": [1, 1, 0.7]}, layout="constrained")
    for row, res in zip(axes, results):
        vmax = float(max(np.abs(res[c]["state"][0]).max() for c in ("none", "ddpg")))
        where = f"L = {res['L']:g}, {res['n_actuators']} actuators ({res['plant']})"
        _spacetime(row[0], res["none"]["time"], _x(res["none"]), res["none"]["state"][0], title=f"uncontrolled, {where}",
                   vmax=vmax)
        im = _spacetime(row[1], res["ddpg"]["time"], _x(res["ddpg"]), res["ddpg"]["state"][0], res["t_on"],
                        title=f"π_{name} towards {res['target']} from t = {res['t_on']:g}, {where}", vmax=vmax)
        fig.colorbar(im, ax=row[1], label="v")
        for c, label in (("none", "uncontrolled"), ("ddpg", f"π_{name}")):
            row[2].plot(res[c]["time"], res[c]["distance"][0], label=label)
        row[2].axhline(0.1, color="r", ls=":", lw=1, label="success threshold 0.1")
        row[2].axvline(res["t_on"], color="k", ls="--", lw=1)
        row[2].set(yscale="log", xlabel="t", ylabel=f"RMS distance to {res['target']}")
        row[2].legend(fontsize=8)
    return _save(fig, out / f"at_size_{name}.png")


def fig_transitions(results, out: Path) -> str:
    fig, axes = plt.subplots(2, len(results), figsize=(5 * len(results), 7), squeeze=False)
    for col, res in enumerate(results):
        _spacetime(axes[0, col], res["time"], _x(res), res["state"][0], res["t_on"],
                   f"{res['start']} -> {res['target']} (π_{res['target']} on at t = {res['t_on']:g})")
        ax = axes[1, col]
        ax.plot(res["time"], res["distance"][0], label=f"to {res['target']}")
        sol = solutions.load()[res["start"]][0]
        d_start = np.sqrt(((res["state"][0] - sol) ** 2).mean(-1))
        ax.plot(res["time"], d_start, label=f"from {res['start']}", ls="--")
        ax.axvline(res["t_on"], color="k", ls="--", lw=1)
        ax.set(yscale="log", xlabel="t", ylabel="RMS distance")
        ax.legend(fontsize=8)
    return _save(fig, out / "transitions.png")


def fig_robustness(res, out: Path) -> str:
    fig = plt.figure(figsize=(15, 4.8), layout="constrained")
    axes = [fig.add_subplot(1, 3, 1), fig.add_subplot(1, 3, 2, projection="3d"), fig.add_subplot(1, 3, 3)]
    _light_and_mean(axes[0], res["time"], res["distance"], "C0", "mean")
    axes[0].axhline(0.1, color="r", ls=":", lw=1)
    axes[0].set(yscale="log", xlabel="t", ylabel=f"RMS distance to {res['target']}",
                title=f"π_{res['target']} from {len(res['distance'])} random states")
    for f in res["fourier"]:
        _phase3d(axes[1], f)
    _mark_solutions(axes[1])
    axes[1].legend(fontsize=7, loc="upper left")
    times = [np.nan if t is None else t for t in res["summary"]["time_to_target"]]
    axes[2].bar(np.arange(1, len(times) + 1), times)
    axes[2].set(xlabel="initial condition", ylabel="time to target", title="time to reach d < 0.1 for good")
    return _save(fig, out / f"robustness_{res['target']}.png")


def fig_baselines(results: dict, out: Path, name: str | None = None) -> str:
    fig, ax = plt.subplots(figsize=(8, 5))
    for controller, res in results.items():
        s = res["summary"]
        _light_and_mean(ax, res["time"], res["distance"], COLOURS[controller], f"{controller}: {s['successes']}/{s['n']}")
    res = next(iter(results.values()))
    ax.axvline(res["t_on"], color="k", ls="--", lw=1)
    ax.axhline(0.1, color="r", ls=":", lw=1)
    ax.set(yscale="log", xlabel="t", ylabel=f"RMS distance to {res['target']}",
           title=f"{res['target']}: DDPG, LQR, LQG and no control, same {s['n']} initial conditions")
    ax.legend()
    return _save(fig, out / f"baselines_{name or res['target']}.png")


def fig_noise_delay(study: dict, target: str, out: Path) -> str:
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, kind, xlabel in ((axes[0], "noise", "sensor noise std"), (axes[1], "delay", "observation delay (control steps)")):
        levels = study[kind]["levels"]
        for name, rows in study[kind].items():
            if name == "levels":
                continue
            ax.plot(levels, [r["success_rate"] for r in rows], marker="o", color=COLOURS[name], label=name)
        ax.set(xlabel=xlabel, ylabel="success rate", ylim=(-0.05, 1.05), title=f"{target}: success against {kind}")
        ax.legend()
    return _save(fig, out / f"noise_delay_{target}.png")


def fig_time_ecdf(study: dict, target: str, out: Path, t_end: float = 100.0, within: float = 20.0) -> str:
    """Distribution of the per-start time to target: for each controller, the share of the starts
    reached (and held) by time t. Starts never reached stay above the curve's end."""
    fig, ax = plt.subplots(figsize=(8, 5))
    for name, s in study.items():
        times = np.sort([t for t in s["time_to_target"] if t is not None])
        n = len(s["time_to_target"])
        k = int(sum(t <= within for t in times))
        lo, hi = wilson_interval(k, n)
        label = f"{name}: {k}/{n} within {within:g} [{100 * lo:.0f}-{100 * hi:.0f} %]"
        ax.step(np.concatenate([[0.0], times, [t_end]]), np.concatenate([[0.0], np.arange(1, len(times) + 1),
                [len(times)]]) / n, where="post", color=COLOURS.get(name, None), label=label,
                ls="--" if name == "reference" else "-")
    ax.axvline(within, color="r", ls=":", lw=1)
    ax.set(xlim=(0, t_end), ylim=(0, 1.02), xlabel="time to target (d < 0.1 from then on)",
           ylabel="share of starts", title=f"{target}: time to target from the same {n} evaluation starts")
    ax.legend(loc="lower right")
    return _save(fig, out / f"time_ecdf_{target}.png")


def _row(target, name, s):
    return {"target": target, "controller": name, "successes": s["successes"], "n": s["n"],
            "reached": s["reached"], "time_median": s["time_median"], "time_worst": s["time_worst"],
            "final_distance_mean": round(s["final_distance_mean"], 4),
            "actuation_energy": round(s["actuation_energy"], 4)}


def make_figures(target: str = "E2", out="runs/figures", experiments=EXPERIMENTS, n: int = 15,
                 t_end: float = 100.0, t_uncontrolled: float = 3000.0, policies=None, log=print,
                 noise_levels=(0.0, 0.01, 0.05, 0.1, 0.2), delay_levels=(0, 1, 2, 3, 4), ecdf_n: int = 128,
                 references=None) -> dict:
    """Run ``experiments`` and write their figures and summaries under ``out``; returns what was written.

    ``target`` picks the policy of the per-target experiments (closed loop, baselines, noise and
    delay); ``"all"`` runs them for E1, E2 and E3 (noise and delay for E2 only, as the paper's
    future-work question is asked of π_E2). ``policies`` maps targets to policy files
    (default: the shipped policies). ``time_ecdf`` runs DDPG, LQR and LQG from ``ecdf_n``
    evaluation starts; ``references`` is a folder of reference JSON files: ``<target>_best_n<ecdf_n>.json``
    (``ks-torchrl reference``, the best per start) or else ``<target>_n<ecdf_n>.json``
    (``ks-torchrl optimal``), whose times join the figure as the full-knowledge reference.
    """
    unknown = set(experiments) - set(EXPERIMENTS)
    if unknown:
        raise ValueError(f"unknown experiments {sorted(unknown)}; valid: {', '.join(EXPERIMENTS)}")
    if target == "burgers":
        return _burgers_figures(Path(out), n, t_end, (policies or {}).get("burgers", "burgers"), log)
    if target in SIZE_PLANTS:
        return _size_figures(Path(out), target, t_end, log)
    targets = ("E1", "E2", "E3") if target == "all" else (target,)
    if any(t not in ("E1", "E2", "E3") for t in targets):
        raise ValueError(f"unknown target {target!r}; valid: E1, E2, E3, all, burgers, {', '.join(SIZE_PLANTS)}")
    policies = {t: t for t in ("E1", "E2", "E3")} | dict(policies or {})
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written, summary = {}, {"rows": []}
    if "uncontrolled" in experiments:
        log(f"uncontrolled run of {t_uncontrolled:g} time units")
        written["uncontrolled"] = fig_uncontrolled(X.uncontrolled(t_uncontrolled), out)
    for t in targets:
        if "closed_loop" in experiments or "baselines" in experiments:
            log(f"closed loop {t}: DDPG, LQR, LQG, no control from {n} initial conditions")
            results = X.compare(policies[t], n=n, t_end=t_end)
            if "closed_loop" in experiments:
                written[f"closed_loop_{t}"] = fig_closed_loop(results["ddpg"], out)
            if "baselines" in experiments:
                written[f"baselines_{t}"] = fig_baselines(results, out)
            summary["rows"] += [_row(t, c, r["summary"]) for c, r in results.items()]
        if "noise_delay" in experiments and (target != "all" or t == "E2"):
            log(f"noise and delay study {t}")
            study = X.noise_delay_study(policies[t], noise=noise_levels, delay=delay_levels, n=n, t_end=t_end)
            written[f"noise_delay_{t}"] = fig_noise_delay(study, t, out)
            summary[f"noise_delay_{t}"] = {k: {c: v if c == "levels" else [_row(t, c, s) for s in v]
                                               for c, v in d.items()} for k, d in study.items()}
        if "time_ecdf" in experiments:
            # the strongest reference: the best per start of every reference (``ks-torchrl reference``) where there is one
            names = (f"{t}_best_n{ecdf_n}.json", f"{t}_n{ecdf_n}.json")
            ref = next((Path(references) / name for name in names if references and (Path(references) / name).is_file()),
                       None)
            log(f"time to target {t}: DDPG, LQR, LQG from {ecdf_n} starts" + (f", reference {ref}" if ref else ""))
            study = X.time_to_target_study(policies[t], n=ecdf_n, t_end=t_end, reference=ref)
            written[f"time_ecdf_{t}"] = fig_time_ecdf(study, t, out, t_end=t_end)
            summary[f"time_to_target_{t}"] = {c: {"successes": s["successes"], "n": s["n"],
                                                  "time_to_target": s["time_to_target"]} for c, s in study.items()}
    if "transitions" in experiments:
        log("transitions " + ", ".join(f"{a} -> {b}" for a, b in TRANSITIONS))
        results = [X.transition(a, policies[b], t_end=t_end) for a, b in TRANSITIONS]
        written["transitions"] = fig_transitions(results, out)
        summary["transitions"] = [{"start": r["start"], "target": r["target"],
                                   "time_to_target": r["summary"]["time_to_target"][0]} for r in results]
    if "robustness" in experiments:
        log(f"robustness of π_E3 from {min(n, 10)} random states")
        res = X.robustness(policies["E3"], n=min(n, 10), t_end=t_end)
        written["robustness_E3"] = fig_robustness(res, out)
        summary["robustness_E3"] = _row("E3", "ddpg", res["summary"]) | {"time_to_target": res["summary"]["time_to_target"]}
    if "summary" in experiments and not summary["rows"]:
        for t in ("E1", "E2", "E3"):
            results = X.compare(policies[t], n=n, t_end=t_end)
            summary["rows"] += [_row(t, c, r["summary"]) for c, r in results.items()]
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    written["summary.json"] = str(out / "summary.json")
    if summary["rows"]:
        with open(out / "summary.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(summary["rows"][0]))
            w.writeheader()
            w.writerows(summary["rows"])
        written["summary.csv"] = str(out / "summary.csv")
    return {"written": written, "summary": summary}


def _size_figures(out: Path, policy: str, t_end, log) -> dict:
    """The shipped local policy ``policy`` on its own plant and on those of :data:`SIZE_PLANTS`
    (trained at one size, run at the others), from one evaluation start each."""
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for plant in SIZE_PLANTS[policy]:
        log(f"{policy} on the plant of {plant or policy}: uncontrolled and controlled, {t_end:g} time units")
        results.append(X.at_size(policy, plant, n=1, t_end=t_end))
    # "ddpg" is the experiments' key of the learned policy, whatever trained it: the rows name the policy
    rows = [{"plant": r["plant"], "L": r["L"], "n_actuators": r["n_actuators"],
             "controller": "none" if c == "none" else f"policy {policy}",
             "final_distance": float(r[c]["summary"]["final_distance"][0]),
             "time_to_target": r[c]["summary"]["time_to_target"][0]} for r in results for c in ("none", "ddpg")]
    written = {f"at_size_{policy}": fig_at_size(results, out, policy)}
    (out / f"at_size_{policy}.json").write_text(json.dumps(rows, indent=1))
    written[f"at_size_{policy}.json"] = str(out / f"at_size_{policy}.json")
    return {"written": written, "summary": {"rows": []}, "at_size": rows}


def _burgers_figures(out: Path, n, t_end, policy, log) -> dict:
    """The second system (reaction-Burgers, hold v = 0): closed loop and the baselines."""
    out.mkdir(parents=True, exist_ok=True)
    log(f"reaction-Burgers: DDPG, LQR, LQG, no control from {n} settled shocks")
    results = X.compare(policy, n=n, t_end=t_end)
    written = {"closed_loop_burgers": fig_closed_loop(results["ddpg"], out, name="burgers"),
               "baselines_burgers": fig_baselines(results, out, name="burgers")}
    summary = {"rows": [_row("burgers", c, r["summary"]) for c, r in results.items()]}
    (out / "summary_burgers.json").write_text(json.dumps(summary, indent=1))
    written["summary_burgers.json"] = str(out / "summary_burgers.json")
    return {"written": written, "summary": summary}


def format_summary(rows) -> str:
    head = f"{'target':6} {'controller':10} {'success':>8} {'reached':>7} {'t median':>8} {'t worst':>7} {'final d':>8} {'energy':>7}"
    lines = [head]
    for r in rows:
        tm = "-" if r["time_median"] is None else f"{r['time_median']:.1f}"
        tw = "-" if r["time_worst"] is None else f"{r['time_worst']:.1f}"
        lines.append(f"{r['target']:6} {r['controller']:10} {r['successes']:>3}/{r['n']:<4} {r['reached']:>7} "
                     f"{tm:>8} {tw:>7} {r['final_distance_mean']:>8.3f} {r['actuation_energy']:>7.3f}")
    return "\n".join(lines)


__all__ = ["EXPERIMENTS", "format_summary", "make_figures"]
