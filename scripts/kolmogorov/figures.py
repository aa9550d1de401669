"""Figures of a controller of Kolmogorov flow, from the evaluation starts of a recipe (default K40_easy):

* docs/figures/kolmogorov_snapshots_<recipe>.png: the vorticity of one start, uncontrolled and controlled
  (rows), at t = 0, 5, 10, 20 (columns), one colour scale; each title gives t and d / (Re/n);
* docs/figures/kolmogorov_distance_<recipe>.png: d / (Re/n) (log scale) and D / D_lam over time from
  `n` starts, one column per controller: the policy, the proportional law (gain 8), and the
  open-loop actions of a JSON file if given; the uncontrolled median in grey in every panel.

The controlled row of the snapshots is the first column's controller. `--policy` is a policy file (run
on its own recipe's plant, from that recipe's evaluation starts: the recipe's own if their plane keys
agree), `proportional` (the law stands for the policy: one column) or `none` (the law's column alone).
`--open-loop` is a JSON file whose "actions" are (n, K, m) amplitudes from the same starts, replayed
open loop (zero after K); nothing in the package writes one yet (`ks-torchrl optimal`'s JSON has no
actions). The runs are ks_torchrl.pipeline.evaluate.run_policy's: the evaluation's starts and env.

    python scripts/kolmogorov/figures.py [--policy policy.pt|proportional|none] [--recipe K40_easy] [--n 16]
"""
import argparse
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from ks_torchrl.analysis.experiments import make_controller  # noqa: E402
from ks_torchrl.envs import make_env  # noqa: E402
from ks_torchrl.pipeline.config import load_config  # noqa: E402
from ks_torchrl.pipeline.evaluate import load_policy, run_policy, summarise  # noqa: E402

SNAPSHOT_TIMES = (0.0, 5.0, 10.0, 20.0)


def replay(actions: torch.Tensor):
    """A policy of the dense interface that applies ``actions[:, k]`` at control step k (zero after)."""
    padded = torch.cat([actions, torch.zeros_like(actions[:, :1])], 1).float()

    def policy(td):
        k = td["step_count"][..., 0].clamp(max=padded.shape[1] - 1)
        return td.set("action", padded[torch.arange(padded.shape[0]), k])
    return policy


def controllers(args, cfg) -> dict:
    """label -> (recipe, policy), the uncontrolled run last."""
    out = {}
    if args.policy not in ("none", "proportional"):
        pcfg, actor, _ = load_policy(args.policy)   # on its own recipe's plant and bank
        out[f"policy {args.policy}"] = (pcfg, actor)
    out[f"proportional k={args.gain:g}"] = (cfg, make_controller("proportional", cfg, gain=args.gain))
    if args.open_loop:
        actions = torch.tensor(json.loads(Path(args.open_loop).read_text())["actions"])[:args.n]
        out[f"open loop {Path(args.open_loop).stem}"] = (cfg, replay(actions))
    out["uncontrolled"] = (cfg, make_controller("none", cfg))
    return out


def snapshots(runs, grid, box, scale, path):
    (label, ctrl), free = next(iter(runs.items())), runs["uncontrolled"]
    rows = [("uncontrolled", free), (label, ctrl)]
    vmax = max(float(r["snap"].abs().max()) for _, r in rows)
    columns = len(ctrl["snap_at"])
    fig, axes = plt.subplots(2, columns, figsize=(3 * columns + 1, 6.2), squeeze=False, layout="constrained")
    for i, (name, r) in enumerate(rows):
        for j, (t, k) in enumerate(r["snap_at"]):
            im = axes[i, j].imshow(r["snap"][j].reshape(grid), origin="lower", cmap="RdBu_r", vmin=-vmax, vmax=vmax,
                                   interpolation="bilinear", extent=(0, box[0], 0, box[1]))
            axes[i, j].set_title(f"{name}\nt = {t:g}, d/(Re/n) = {float(r['distance'][0, k]) / scale:.3g}", fontsize=9)
            axes[i, j].set_xticks([]), axes[i, j].set_yticks([])
    fig.colorbar(im, ax=axes, shrink=0.8, label="vorticity")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def distances(runs, cfg, scale, path):
    shown = [k for k in runs if k != "uncontrolled"]
    free = runs["uncontrolled"]
    fig, axes = plt.subplots(2, len(shown), figsize=(4.5 * len(shown), 6), sharex=True, sharey="row", squeeze=False)
    for j, label in enumerate(shown):
        r = runs[label]
        s = summarise(r, cfg.eval)
        axes[0, j].set_title(f"{label}: {s['successes']}/{s['n']} within {cfg.eval.success_within:g}, "
                             f"{s['reached']} held", fontsize=9)
        for row, key, unit in ((0, "distance", scale), (1, "dissipation_ratio", 1.0)):
            ax = axes[row, j]
            ax.plot(r["time"], (r[key] / unit).T, lw=0.7, alpha=0.6)
            ax.plot(free["time"], (free[key] / unit).median(0).values, color="grey", ls="--", lw=1.5,
                    label="uncontrolled (median)")
        axes[0, j].set_yscale("log")
        axes[0, j].axhline(cfg.eval.success_distance / scale, color="k", lw=0.8, ls=":")
        axes[1, j].axhline(1.0, color="k", lw=0.8, ls=":")
        axes[1, j].set_xlabel("t")
    axes[0, 0].set_ylabel("d / (Re/n)"), axes[1, 0].set_ylabel("D / D_lam")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="none", help="a policy file, proportional, or none")
    p.add_argument("--recipe", default="K40_easy")
    p.add_argument("--n", type=int, default=16, help="evaluation starts")
    p.add_argument("--gain", type=float, default=8.0, help="the proportional law's gain")
    p.add_argument("--open-loop", default=None, help='a JSON file with "actions" (n, K, m) from the same starts')
    p.add_argument("--start", type=int, default=0, help="the start of the snapshots")
    p.add_argument("--t-end", type=float, default=None, help="default: the recipe's eval.t_end")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default="docs/figures")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    cfg = load_config(args.recipe, ["stages=[ddpg]", "network.actor=dense"])   # the laws' interface: every probe, every source
    t_end = args.t_end or cfg.eval.t_end
    base = make_env(cfg, batch=1, train=False).base_env
    scale, grid = base.distance_scale, base.solver.grid.shape
    runs = {}
    for label, (c, policy) in controllers(args, cfg).items():
        r = run_policy(c, policy, args.n, t_end)
        at = [(t, int(round(t / float(r["time"][1])))) for t in SNAPSHOT_TIMES if t <= float(r["time"][-1])]
        runs[label] = {"time": r["time"], "distance": r["distance"], "dissipation_ratio": r["dissipation_ratio"],
                       "actuation_power": r["actuation_power"], "action": r["action"], "snap_at": at,
                       "snap": r["state"][args.start, [k for _, k in at]]}
        s = summarise(r, c.eval)
        print(f"{label}: {s['successes']}/{s['n']} within, mean D/D_lam {s['dissipation_ratio']:.3f}, "
              f"actuation power {s['actuation_power']:.3g} ({time.perf_counter() - t0:.0f} s)", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    snap = {k: {**r, "distance": r["distance"][args.start:args.start + 1]} for k, r in runs.items()}   # its start
    snapshots(snap, grid, tuple(cfg.env.box), scale, out / f"kolmogorov_snapshots_{args.recipe}.png")
    distances(runs, cfg, scale, out / f"kolmogorov_distance_{args.recipe}.png")
    print(f"wrote {out}/kolmogorov_{{snapshots,distance}}_{args.recipe}.png in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
