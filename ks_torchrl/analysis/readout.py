r"""What a controller's input knows of the state: a linear readout from the sensor window (or a
memory actor's memory, :class:`~ks_torchrl.agents.networks.MemoryActor`) to the full state, beside the moving-horizon estimator on the same closed loops.

Along a policy's closed loops from ``fit_n`` validation-bank starts, the readout

.. math:: \hat v_k = W^\top [\,z_k,\ 1\,],\qquad
          \min_W \sum_{\text{starts},\,k} |W^\top [z_k, 1] - v_k|^2 + \lambda |W|^2

is fitted by ridge regression (scipy's symmetric solve) from the features :math:`z_k`: the last
``K`` readings of the sensors (the window a ``K``-frame actor sees, padded at the start by repeating
the first reading, as TorchRL's ``CatFrames`` does), or the hidden state of a memory actor.
On the closed loops of ``n`` evaluation-bank starts it is scored by the RMS state error
:math:`|\hat v_k - v_k| / \sqrt N` at the times asked, median and 90th percentile over the
starts. The estimator (:class:`~ks_torchrl.agents.mhe.MovingHorizonEstimator`) runs beside it on
the same recorded readings and actions, after the fact: it does not act.

Written here because it is this project's measurement; the regression is scipy's.

Examples:
    >>> import torch
    >>> readings = torch.arange(6.0).reshape(1, 3, 2)   # one run, 3 steps, 2 sensors
    >>> windows(readings, 2)[0].tolist()
    [[0.0, 1.0, 0.0, 1.0], [0.0, 1.0, 2.0, 3.0], [2.0, 3.0, 4.0, 5.0]]
"""
from __future__ import annotations

import math
import time

import numpy as np
import scipy.linalg
import torch

from ..agents.mhe import MovingHorizonEstimator
from ..envs.make import EVAL_BANK_SEED, VALIDATION_BANK_SEED, make_env
from ..pipeline.evaluate import load_policy, run_policy

#: Times (time units after the start) at which the readout's error is reported.
TIMES = (2.5, 5.0, 10.0, 20.0)


def windows(readings: torch.Tensor, frames: int) -> torch.Tensor:
    """``(n, steps, frames * s)`` sensor windows from ``(n, steps, s)`` readings, oldest first;
    before ``frames`` readings exist, the first one is repeated (``CatFrames``' padding)."""
    if frames < 1:
        raise ValueError(f"frames={frames!r} must be a positive integer")
    pad = readings[:, :1].expand(-1, frames - 1, -1)
    padded = torch.cat([pad, readings], dim=1)
    return torch.cat([padded[:, i:i + readings.shape[1]] for i in range(frames)], dim=-1)


def fit_readout(features: torch.Tensor, states: torch.Tensor, ridge: float = 1e-6) -> np.ndarray:
    """Ridge weights ``(F + 1, N)`` from ``features`` ``(..., F)`` to ``states`` ``(..., N)``; ``ridge``
    is relative to the mean diagonal of the normal matrix."""
    x = features.reshape(-1, features.shape[-1]).double().numpy()
    x = np.concatenate([x, np.ones((len(x), 1))], axis=1)
    y = states.reshape(-1, states.shape[-1]).double().numpy()
    gram = x.T @ x
    gram += ridge * np.trace(gram) / len(gram) * np.eye(len(gram))
    return scipy.linalg.solve(gram, x.T @ y, assume_a="pos")


def apply_readout(weights: np.ndarray, features: torch.Tensor) -> torch.Tensor:
    ones = torch.ones(*features.shape[:-1], 1, dtype=torch.float64)
    return torch.cat([features.double(), ones], dim=-1) @ torch.from_numpy(weights)


def error_at(error: torch.Tensor, dt: float, times=TIMES) -> dict:
    """``{"t5": {"median": ..., "p90": ...}, ...}`` of an ``(n, steps)`` error at step ``round(t / dt)``."""
    out = {}
    for t in times:
        k = min(error.shape[1] - 1, int(round(t / dt)))
        out[f"t{t:g}"] = {"median": float(error[:, k].median()), "p90": float(error[:, k].quantile(0.9))}
    return out


def rms(estimate: torch.Tensor, states: torch.Tensor) -> torch.Tensor:
    return (estimate.double() - states.double()).pow(2).mean(-1).sqrt()


def closed_loops(cfg, actor, n: int, t_end: float, bank_seed: int) -> dict:
    """The policy's closed loops: ``readings`` ``(n, steps, s)``, the ``state`` before each action
    ``(n, steps, N)``, the ``action`` ``(n, steps, m)`` and the control step ``dt``."""
    memory = cfg.network.memory != "none"
    res = run_policy(cfg, actor, n, t_end, bank_seed=bank_seed, keep=[("next", "recurrent_state")] if memory else [])
    s = res["observation"].shape[-1] // max(1, cfg.env.frame_stack)
    out = {"readings": res["observation"][..., -s:].double(), "state": res["state"][:, :-1].double(),
           "action": res["action"].double(), "dt": float(res["time"][1])}
    if memory:   # the memory the action at each step reads (after that step's reading)
        out["memory"] = res[("next", "recurrent_state")].flatten(-2).double()
    return out


def mhe_errors(plant, loops: dict, window: float, iters: int, lr: float, candidates=None) -> torch.Tensor:
    """The estimator's RMS error ``(n, steps)`` along recorded closed loops (it sees the readings and
    the actions applied, as it would in the loop), with the settings of ``ks-torchrl mpc estimator=mhe``."""
    mhe = MovingHorizonEstimator(plant, window=window, iters=iters, lr=lr, candidates=candidates)
    mhe.reset()
    readings, actions = loops["readings"].to(plant.dtype), loops["action"].to(plant.dtype)
    estimates = []
    for k in range(readings.shape[1]):
        estimates.append(mhe.update(readings[:, k], None if k == 0 else actions[:, k - 1]).double().cpu())
    return rms(torch.stack(estimates, 1), loops["state"])


def readout(policy: str = "E1", frames=(8, 16, 32), fit_n: int = 256, n: int = 128, t_end: float = 20.25,
            ridge: float = 1e-6, mhe_n: int = 16, mhe_window: float = 5.0, mhe_iters: int = 30,
            mhe_lr: float = 0.02, mhe_candidates: int = 256, times=TIMES, log=print) -> dict:
    """The readout of each window length in ``frames`` along ``policy``'s closed loops (fitted on
    ``fit_n`` validation-bank starts, scored on ``n`` evaluation-bank starts), and the estimator's
    error on the first ``mhe_n`` of the evaluation starts (0: none)."""
    if not frames or any(int(k) < 1 for k in frames):
        raise ValueError(f"frames={list(frames)!r}: give positive window lengths")
    for key, value in (("fit_n", fit_n), ("n", n)):
        if value < 1:
            raise ValueError(f"{key}={value!r} must be a positive integer")
    if not 0 <= mhe_n <= n:
        raise ValueError(f"mhe_n={mhe_n!r} must be in [0, n={n}]")
    cfg, actor, _ = load_policy(policy)
    t0 = time.perf_counter()
    fit = closed_loops(cfg, actor, fit_n, t_end, VALIDATION_BANK_SEED)
    ev = closed_loops(cfg, actor, n, t_end, EVAL_BANK_SEED)
    dt = ev["dt"]
    out = {"policy": str(policy), "target": cfg.env.target, "n": n, "fit_n": fit_n, "t_end": t_end, "ridge": ridge,
           "policy_frames": int(cfg.env.frame_stack), "window": {}}
    for k in frames:
        weights = fit_readout(windows(fit["readings"], int(k)), fit["state"], ridge)
        err = rms(apply_readout(weights, windows(ev["readings"], int(k))), ev["state"])
        out["window"][str(int(k))] = {"time_units": int(k) * dt, **error_at(err, dt, times)}
        log(f"{cfg.env.target}: {int(k)} readings ({int(k) * dt:g} time units): "
            + ", ".join(f"t={t[1:]} {v['median']:.3f}" for t, v in error_at(err, dt, times).items()))
    if "memory" in ev:   # a memory actor: the readout from its memory
        weights = fit_readout(fit["memory"], fit["state"], ridge)
        err = rms(apply_readout(weights, ev["memory"]), ev["state"])
        out["memory"] = {"size": int(ev["memory"].shape[-1]), **error_at(err, dt, times)}
        log(f"{cfg.env.target}: the policy's memory ({out['memory']['size']} values): "
            + ", ".join(f"t={t[1:]} {v['median']:.3f}" for t, v in error_at(err, dt, times).items()))
    if mhe_n:
        plant = make_env(cfg, batch=mhe_n, train=False).base_env.plant
        train_env = make_env(cfg, batch=1).base_env   # candidates from the training sampler, never the evaluation bank
        cands = (train_env.initial.sample(mhe_candidates, train_env.rng).reshape(-1, plant.grid_size)
                 if mhe_candidates > 0 else None)
        sub = {key: value[:mhe_n] if torch.is_tensor(value) else value for key, value in ev.items()}
        t_mhe = time.perf_counter()
        err = mhe_errors(plant, sub, mhe_window, mhe_iters, mhe_lr, cands)
        out["mhe"] = {"n": mhe_n, "window": mhe_window, "iters": mhe_iters, "lr": mhe_lr, "candidates": mhe_candidates,
                      "seconds": time.perf_counter() - t_mhe, **error_at(err, dt, times)}
        log(f"{cfg.env.target}: moving-horizon estimator ({mhe_n} starts): "
            + ", ".join(f"t={t[1:]} {v['median']:.3f}" for t, v in error_at(err, dt, times).items()))
    out["wall_s"] = time.perf_counter() - t0
    out["baseline_rms"] = float(rms(ev["state"].mean((0, 1)).expand_as(ev["state"]), ev["state"]).median())
    if not math.isfinite(out["baseline_rms"]):
        raise FloatingPointError(f"{policy}: the closed loops are not finite")
    return out


__all__ = ["TIMES", "apply_readout", "closed_loops", "error_at", "fit_readout", "mhe_errors", "readout", "windows"]
