r"""Open-loop optimal control through the differentiable solver: what full knowledge can reach.

A reference for the learned controllers, not a controller: from the same starts as
:func:`~ks_torchrl.pipeline.evaluate.evaluate_policy` (the evaluation attractor bank, same seed), it
optimises the whole actuation sequence :math:`a_{k} = b \tanh\theta_{k}` (one amplitude vector
per control interval, :math:`|a_i| \le b`, the env's bound) for ``horizon`` time units, knowing
the full initial state and the model. The objective is

.. math:: J(\theta) = \frac1K \sum_{k=1}^{K} \log\big(d(t_k) + 10^{-3}\big),

the mean log RMS distance to the target over the horizon, which rewards an early approach as
much as a close one. Its gradient comes from ``torch.autograd`` through the solver's own steps
(``torch.fft``), and :class:`torch.optim.Adam` descends it. Nothing here is specific to KS: any
system of :mod:`ks_torchrl.envs.systems` works.

The optimiser is local. A start it brings below ``success_distance`` gives an *achievable*
time (an upper bound of the minimum time with these actuators); a start it does not reach
proves nothing about the minimum time, though it says the problem is hard for gradient methods.
Written here because no library in the stack does trajectory optimisation through a
``torch`` PDE solver; it is 40 lines of autograd and Adam.
"""
from __future__ import annotations

import math
import time as _time

import torch
from omegaconf import DictConfig

from ..agents.mhe import MovingHorizonEstimator, OutputFeedbackMPC
from ..agents.mpc import MPC
from ..envs.make import make_env
from ..pipeline.evaluate import run_policy, summarise
from ..plant import OBJECTIVES, closed_loop, first_hit_times
from ..plant import objective as objective_value


def closed_loop_actions(cfg: DictConfig, policy, n: int, horizon: float, seed: int = 12345) -> dict:
    """A controller's own actions over ``horizon`` from the same ``n`` starts as
    :func:`open_loop_optimal` (and :func:`~ks_torchrl.pipeline.evaluate.evaluate_policy`): ``action``
    ``(n, K, n_actuators)`` and its first-hit times ``time_to_target``, to warm-start the
    optimiser so that its reference is at least as good as the controller on every start."""
    res = run_policy(cfg, policy, n, horizon, seed=seed)
    dt = float(res["time"][1] - res["time"][0])
    return {"action": res["action"].double(),
            "time_to_target": first_hit_times(res["distance"][:, 1:], dt, cfg.eval.success_distance)}


def per_start_ratios(times, reference) -> dict:
    """Start by start, ``times / reference`` where both are reached: median, 90th percentile,
    the number of such starts and of those where ``times`` is shorter."""
    pairs = [(t, r) for t, r in zip(times, reference) if t is not None and r is not None and r > 0]
    if not pairs:
        return {"both_reached": 0, "ratio_median": None, "ratio_p90": None, "faster": 0}
    ratios = sorted(t / r for t, r in pairs)
    q = lambda p: ratios[min(len(ratios) - 1, int(math.ceil(p * len(ratios))) - 1)]   # noqa: E731
    return {"both_reached": len(pairs), "ratio_median": q(0.5), "ratio_p90": q(0.9),
            "faster": sum(t < r for t, r in pairs)}


def against_reference(result: dict, reference: dict, within: float = 20.0) -> dict:
    """A controller's evaluation ``result`` (of :func:`~ks_torchrl.pipeline.evaluate.evaluate_policy`)
    start by start against a reference JSON of the same starts (``docs/optimal/<T>_best_n128.json``):
    both within-``within`` counts (the controller's: its successes, reached within ``within`` and
    held; the reference's: first hits), the share of the reference's, the 80 % bar, and the
    per-start time ratios (:func:`per_start_ratios`; the controller's time is the one from which it
    stays below, which for a controller that holds is its first hit but for one that leaves and
    returns is later)."""
    ref_times = reference.get("time_to_target")
    if not isinstance(ref_times, list) or len(ref_times) != result["n"]:
        raise ValueError(f"the reference has {len(ref_times) if isinstance(ref_times, list) else 'no'} per-start "
                         f"times, the evaluation {result['n']} starts: evaluate on the reference's starts (n=)")
    if reference.get("target", result["target"]) != result["target"]:
        raise ValueError(f"the reference is for {reference['target']}, the policy for {result['target']}")
    if reference.get("bank", "evaluation") != result.get("bank", "evaluation"):
        raise ValueError(f"the reference is on the {reference.get('bank', 'evaluation')} bank, the evaluation on "
                         f"the {result.get('bank', 'evaluation')} bank")
    ref_within = sum(t is not None and t <= within for t in ref_times)
    return {"reference_within": ref_within, "within": result["successes"],
            "share_of_reference": result["successes"] / ref_within if ref_within else None,
            "bar_80": math.ceil(0.8 * ref_within), **per_start_ratios(result["time_to_target"], ref_times)}


def open_loop_optimal(cfg: DictConfig, n: int = 15, horizon: float = 20.0, iters: int = 400,
                      lr: float = 0.05, seed: int = 12345, initial=None, log=None, warm_start=None,
                      objective: str = "log_distance", tau: float = 0.25, stop=None,
                      bank_seed: int | None = None) -> dict:
    r"""Optimise open-loop actuation from ``n`` evaluation starts of ``cfg``'s system and target
    (or of the attractor bank ``bank_seed``, as :func:`~ks_torchrl.pipeline.evaluate.evaluate_policy` draws them).

    Returns per start the earliest time :math:`d < 0.1` was reached in any iterate
    (``time_to_target``, ``None`` if never), and the final distance, the minimum distance and
    the actuation of the last iterate, with the objective's history.

    ``stop``: a :class:`~ks_torchrl.pipeline.faults.StopRequest`; once it is set (SIGTERM,
    SIGINT) the iterations end and the result holds the best times so far (``interrupted``,
    ``iters_done``). Iterates whose objective or gradient is not finite are skipped and counted
    (``skipped``); no non-finite value reaches the result.

    ``warm_start``: actions ``(n, K', n_actuators)`` to start from instead of zero (a
    controller's, from :func:`closed_loop_actions`; padded with zeros or cut to the horizon).
    Since the first iterate replays them, every start's time is then at most the controller's.
    ``objective="soft_time"`` aims at minimum time: the mean over the horizon of
    :math:`\sigma((\log d - \log d_s)/	au)`, a smooth count of the control steps spent above the
    success distance :math:`d_s`, plus a tenth of the log-distance objective for a gradient far
    from the target.

    Examples:
        >>> from ks_torchrl.pipeline.config import load_config
        >>> from ks_torchrl.envs import PerturbedState, get_system
        >>> cfg = load_config("E2", ["env.compile_gradient=false"])   # a short run: eager beats compiling
        >>> near = PerturbedState(get_system("ks").target_state("E2"), amplitude=0.3, max_mode=8)
        >>> r = open_loop_optimal(cfg, n=2, horizon=5.0, iters=20, initial=near)
        >>> r["objective"][-1] < r["objective"][0]
        True
    """
    for name, value in (("n", n), ("iters", iters), ("horizon", horizon), ("tau", tau)):
        if not value > 0:
            raise ValueError(f"open_loop_optimal: {name}={value!r} must be positive")
    if objective not in OBJECTIVES:
        raise ValueError(f"open_loop_optimal: unknown objective {objective!r}; valid: {', '.join(OBJECTIVES)}")
    env = make_env(cfg, batch=n, train=False, initial=initial, seed=seed, include_state=True,
                   divergence_threshold=1e6, bank_seed=bank_seed)
    env.reset()
    plant = env.base_env.plant
    v0 = env.base_env.state   # the solver's own dtype; the TensorDict's "state" is float32
    dt = plant.control_dt
    K = int(math.ceil(horizon / dt))
    theta = torch.zeros(n, K, plant.n_actuators, dtype=plant.dtype, device=v0.device)
    if warm_start is not None:
        a = torch.as_tensor(warm_start, dtype=plant.dtype, device=v0.device)
        if a.dim() != 3 or a.shape[0] != n or a.shape[2] != plant.n_actuators:
            raise ValueError(f"open_loop_optimal: warm_start must have shape ({n}, K, {plant.n_actuators}), "
                             f"got {tuple(a.shape)}")
        k = min(K, a.shape[1])
        ratio = (a[:, :k] / plant.action_bound).clamp(-1 + 1e-6, 1 - 1e-6)
        theta[:, :k] = torch.atanh(ratio)
    theta.requires_grad_(True)
    opt = torch.optim.Adam([theta], lr=lr)
    best = [None] * n
    history, skipped = [], 0
    t0 = _time.perf_counter()
    d_finite, action_finite, done = None, None, 0
    for it in range(iters):
        if stop is not None and stop.requested:   # SIGTERM/SIGINT: the best times so far are the result
            break
        done = it + 1
        action = plant.action_bound * torch.tanh(theta)
        d = closed_loop(plant, v0, K, actions=action, grad=True).distances[:, 1:]
        hits = first_hit_times(d.detach(), dt, cfg.eval.success_distance)   # a NaN row hits nothing
        best = [h if b is None else (b if h is None else min(b, h)) for b, h in zip(best, hits)]
        loss = objective_value(objective, d, cfg.eval.success_distance, tau)
        opt.zero_grad()
        if torch.isfinite(loss):
            loss.backward()
        if not (torch.isfinite(loss) and torch.isfinite(theta.grad).all()):
            skipped += 1   # a blown-up iterate or gradient: no step; the best times so far stand
            opt.zero_grad()
            continue
        d_finite, action_finite = d.detach(), action.detach()
        opt.step()
        history.append(float(loss.detach()))
        if log is not None and (it % 50 == 0 or it == iters - 1):
            log(f"iteration {it}: objective {history[-1]:.3f}, reached {sum(b is not None for b in best)}/{n}, "
                f"{_time.perf_counter() - t0:.0f} s" + (f", {skipped} non-finite iterates skipped" if skipped else ""))
    d = d_finite if d_finite is not None else torch.full((n, K), float("inf"), dtype=plant.dtype)
    action = action_finite if action_finite is not None else torch.zeros(n, K, plant.n_actuators, dtype=plant.dtype)
    within = [b is not None and b <= cfg.eval.success_within for b in best]
    return {"target": cfg.env.target, "n": n, "horizon": K * dt, "iters": iters, "lr": lr, "objective_name": objective,
            "warm_start": warm_start is not None,
            "within": int(sum(within)), "reached": int(sum(b is not None for b in best)),
            "time_to_target": best, "final_distance": d[:, -1].tolist(), "min_distance": d.min(1).values.tolist(),
            "mean_action_norm": float(action.detach().norm(dim=-1).mean()), "objective": history, "skipped": skipped,
            "iters_done": done, "interrupted": stop.name if stop is not None and stop.requested else None,
            "wall_s": _time.perf_counter() - t0}


def receding_horizon(cfg: DictConfig, n: int = 128, horizon: float = 20.0, iters: int = 5, first_iters: int = 400,
                     t_end: float = 25.0, lr: float = 0.05, objective: str = "soft_time", tau: float = 0.25,
                     seed: int = 12345, initial=None, log=None, estimator: dict | None = None) -> dict:
    """The full-state :class:`~ks_torchrl.agents.mpc.MPC` in the evaluation harness, from the same
    ``n`` starts as :func:`open_loop_optimal` and :func:`~ks_torchrl.pipeline.evaluate.evaluate_policy`.

    ``estimator``: the MPC runs on the estimate of a
    :class:`~ks_torchrl.agents.mhe.MovingHorizonEstimator` (``window``, ``iters``, ``lr``, and
    ``candidates``: that many starts of the recipe's training sampler tracked while its window
    fills; ``replan``: the plan re-optimised at length once the window is full) from the sensors alone (:class:`~ks_torchrl.agents.mhe.OutputFeedbackMPC`): the
    output-feedback reference. The result then holds the estimate's RMS error per start and
    control step (``estimate_error``) and its quantiles over the starts at a few times.

    Returns the evaluation's statistics over ``t_end`` (successes: below the success distance
    within ``eval.success_within`` and held to ``t_end``), the first-hit times
    (``first_hit_times``, as the optimiser reports them) and the cost: seconds per control step
    for the whole batch, and of the first step's longer optimisation.
    """
    plant = make_env(cfg, batch=1, train=False).base_env.plant   # the recipe's plant; run_policy builds the batch
    mpc = MPC(plant, horizon=horizon, iters=iters, first_iters=first_iters, lr=lr, objective=objective,
              success_distance=cfg.eval.success_distance, tau=tau, log=log)
    controller, extra = mpc, {}
    if estimator is not None:
        if cfg.env.observation_delay > 0 or cfg.env.sensor_noise > 0:
            raise ValueError(f"estimator=mhe models neither sensor noise nor delay (env.sensor_noise="
                             f"{cfg.env.sensor_noise}, env.observation_delay={cfg.env.observation_delay})")
        e = {"window": 5.0, "iters": 30, "lr": 0.02, "candidates": 256, "replan": True, **estimator}
        train_env = make_env(cfg, batch=1).base_env   # candidates from the training sampler, never the evaluation bank
        cands = train_env.initial.sample(int(e["candidates"]), train_env.rng).reshape(-1, plant.grid_size) \
            if e["candidates"] > 0 else None
        mhe = MovingHorizonEstimator(plant, window=e["window"], iters=int(e["iters"]), lr=e["lr"], candidates=cands)
        controller = OutputFeedbackMPC(mhe, mpc, replan=bool(e["replan"]))
    t0 = _time.perf_counter()
    res = run_policy(cfg, controller, n, t_end, seed=seed, initial=initial, keep=("estimate",) if estimator else ())
    wall = _time.perf_counter() - t0
    dt = float(res["time"][1] - res["time"][0])
    if estimator is not None:
        err = (res["estimate"].double() - res["state"][:, :-1].double()).pow(2).mean(-1).sqrt()   # (n, steps)
        at = {f"t{t:g}": {q: float(err[:, min(err.shape[1] - 1, int(round(t / dt)))].quantile(v))
                          for q, v in (("median", 0.5), ("p90", 0.9), ("max", 1.0))} for t in (0, 2.5, 5, 10, 20)}
        extra = {"controller": "output_feedback_mpc", "estimator": {**e, "kind": "mhe"},
                 "estimate_error": err.tolist(), "estimate_error_at": at,
                 "estimator_seconds_per_control_step": mhe.stats["seconds"] / max(mhe.stats["steps"], 1),
                 "estimator_switches": mhe.stats["switches"]}
    first = first_hit_times(res["distance"][:, 1:], dt, cfg.eval.success_distance)
    steps = mpc.stats["steps"]
    return {"target": cfg.env.target, "controller": "mpc", "n": n, "horizon": mpc.steps * dt, "iters": iters,
            "first_iters": first_iters, "lr": lr, "objective_name": objective, "t_end": float(res["time"][-1]),
            **summarise(res, cfg.eval), "first_hit_times": first,
            "within": sum(t is not None and t <= cfg.eval.success_within for t in first),
            "optimiser_iterations": mpc.stats["iterations"], "skipped": mpc.stats["skipped"],
            "seconds_per_control_step": mpc.stats["seconds"] / max(steps, 1), "wall_s": wall, **extra}


def best_reference(references: dict, within: float = 20.0) -> dict:
    """Per start, the earliest first-hit time of every reference in ``references`` (name -> result
    of :func:`open_loop_optimal` or :func:`receding_horizon` from the same starts): the strongest
    full-knowledge reference, ``time_to_target`` per start with the name of the one that gave it.

    A reference run on fewer starts (one whose cost forbids them all) covers the first of them:
    the evaluation bank's starts are drawn in order, so ``n=64`` runs the first 64 of ``n=128``.
    The result has as many starts as the largest, and each reference's ``n``."""
    if not references:
        raise ValueError("best_reference: no reference given")
    times = {name: r.get("first_hit_times", r["time_to_target"]) for name, r in references.items()}
    sizes = {name: len(t) for name, t in times.items()}
    targets = {r["target"] for r in references.values()}
    if len(targets) != 1:
        raise ValueError(f"best_reference: the references are of different targets: {sorted(targets)}")
    best, source = [], []
    for k in range(max(sizes.values())):
        time, name = min(((t[k], name) for name, t in times.items() if k < len(t) and t[k] is not None),
                         default=(None, None))
        best.append(time)
        source.append(name)
    return {"target": targets.pop(), "n": len(best), "time_to_target": best, "source": source,
            "within": sum(t is not None and t <= within for t in best), "reached": sum(t is not None for t in best),
            "references": {name: {"n": len(ts), "within": sum(t is not None and t <= within for t in ts),
                                  "best_of": source.count(name), "command": references[name].get("command")}
                           for name, ts in times.items()}}


__all__ = ["against_reference", "best_reference", "closed_loop_actions", "open_loop_optimal", "per_start_ratios", "receding_horizon"]
