r"""Open-loop optimal control through the differentiable solver: what full knowledge can reach.

A reference for the learned controllers, not a controller: from the same starts as
:func:`~ks_torchrl.evaluate.evaluate_policy` (the evaluation attractor bank, same seed), it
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

from .agents.ddpg import make_env


def first_hit_times(distance: torch.Tensor, dt: float, threshold: float) -> list:
    """Per row of ``distance`` (value after control step 1, 2, ...), the first time below ``threshold``."""
    out = []
    for row in distance < threshold:
        idx = torch.nonzero(row).reshape(-1)
        out.append(float((int(idx[0]) + 1) * dt) if idx.numel() else None)
    return out


def open_loop_optimal(cfg: DictConfig, n: int = 15, horizon: float = 20.0, iters: int = 400,
                      lr: float = 0.05, seed: int = 12345, initial=None, log=None) -> dict:
    """Optimise open-loop actuation from ``n`` evaluation starts of ``cfg``'s system and target.

    Returns per start the earliest time :math:`d < 0.1` was reached in any iterate
    (``time_to_target``, ``None`` if never), and the final distance, the minimum distance and
    the actuation of the last iterate, with the objective's history.

    Examples:
        >>> from ks_torchrl.config import load_config
        >>> from ks_torchrl.envs import PerturbedState, get_system
        >>> cfg = load_config("E2")
        >>> near = PerturbedState(get_system("ks").target_state("E2"), amplitude=0.3, max_mode=8)
        >>> r = open_loop_optimal(cfg, n=2, horizon=5.0, iters=20, initial=near)
        >>> r["objective"][-1] < r["objective"][0]
        True
    """
    for name, value in (("n", n), ("iters", iters), ("horizon", horizon)):
        if not value > 0:
            raise ValueError(f"open_loop_optimal: {name}={value!r} must be positive")
    env = make_env(cfg, batch=n, train=False, initial=initial, seed=seed, include_state=True,
                   divergence_threshold=1e6)
    env.reset()
    base = env.base_env
    solver, actuators, target = base.solver, base.actuators, base.target
    v0 = base._state.detach().clone()   # the solver's own dtype; the TensorDict's "state" is float32
    dt = base.control_dt
    K = int(math.ceil(horizon / dt))
    theta = torch.zeros(n, K, actuators.n_actuators, dtype=solver.dtype, device=v0.device, requires_grad=True)
    opt = torch.optim.Adam([theta], lr=lr)
    best = [None] * n
    history = []
    t0 = _time.perf_counter()
    for it in range(iters):
        action = base.action_bound * torch.tanh(theta)
        v, distances = v0, []
        for k in range(K):
            v = solver.advance(v, base.control_interval, actuators.forcing(action[:, k]))
            distances.append((v - target).pow(2).mean(-1).sqrt())
        d = torch.stack(distances, 1)
        objective = torch.log(d + 1e-3).mean()
        opt.zero_grad()
        objective.backward()
        opt.step()
        history.append(float(objective.detach()))
        hits = first_hit_times(d.detach(), dt, cfg.eval.success_distance)
        best = [h if b is None else (b if h is None else min(b, h)) for b, h in zip(best, hits)]
        if log is not None and (it % 50 == 0 or it == iters - 1):
            log(f"iteration {it}: objective {history[-1]:.3f}, reached {sum(b is not None for b in best)}/{n}, "
                f"{_time.perf_counter() - t0:.0f} s")
    d = d.detach()
    within = [b is not None and b <= cfg.eval.success_within for b in best]
    return {"target": cfg.env.target, "n": n, "horizon": K * dt, "iters": iters, "lr": lr,
            "within": int(sum(within)), "reached": int(sum(b is not None for b in best)),
            "time_to_target": best, "final_distance": d[:, -1].tolist(), "min_distance": d.min(1).values.tolist(),
            "mean_action_norm": float(action.detach().norm(dim=-1).mean()), "objective": history,
            "wall_s": _time.perf_counter() - t0}


__all__ = ["first_hit_times", "open_loop_optimal"]
