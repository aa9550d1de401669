r"""The paper's experiments (section 5) and the baseline comparisons, as data; :mod:`figures` draws them.

Every closed-loop experiment goes through :func:`ks_torchrl.pipeline.evaluate.run_policy`, the harness of
``ks-torchrl evaluate``: the same env, initial conditions (evaluation attractor bank, env seed
12345) and observation pipeline for every controller. Controllers (:func:`make_controller`):

* ``"ddpg"``: the deterministic actor of a policy file (no exploration noise);
* ``"lqr"``: full-state LQR about the target (:class:`~ks_torchrl.agents.linear.LQRPolicy`; in a box, on
  the Galerkin truncation of :meth:`~ks_torchrl.agents.linear.LinearModel.from_env`);
* ``"lqg"``: LQR on a steady Kalman estimate from the sensors (:class:`LQGPolicy`; on a line only);
* ``"proportional"``: each actuator against its own sensor's deviation (:class:`ProportionalPolicy`);
* ``"none"``: zero actuation.

**Phase space.** :math:`\hat e_n = 2|\hat v_n|/N`, the moduli of the first three Fourier
coefficients: invariant under translation, so each equilibrium is one point and each traveling
wave too (its moduli are constant).
"""
from __future__ import annotations

import functools
import json
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictModuleBase

from ..solver import solutions
from ..agents.linear import LinearModel, LQGPolicy, LQRPolicy, ProportionalPolicy
from ..envs import FixedState, PerturbedState, get_system, spectral
from ..envs.make import VALIDATION_BANK_SEED, system_options
from ..pipeline.evaluate import evaluate_policy, load_policy, run_policy, summarise
from ..solver import ks_solver

CONTROLLERS = ("ddpg", "lqr", "lqg", "proportional", "none")
#: The controllers of the paper's baseline figures (:func:`compare`).
COMPARED = ("ddpg", "lqr", "lqg", "none")
PHASE_SPACE_NAMES = ("E0", "E1", "E2", "E3", "TW1", "TW2")


class ZeroPolicy(TensorDictModuleBase):
    """No control: zero actuation of ``n_actuators`` actuators."""

    def __init__(self, n_actuators: int = 4):
        super().__init__()
        self.in_keys, self.out_keys, self.n_actuators = ["observation"], ["action"], n_actuators

    def forward(self, td):
        td.set("action", torch.zeros(*td.batch_size, self.n_actuators))
        return td


def fourier_moduli(v, n_modes: int = 3) -> np.ndarray:
    """The env's ``"fourier"`` amplitudes (:func:`ks_torchrl.envs.spectral.fourier_moduli`) of an array."""
    return spectral.fourier_moduli(torch.as_tensor(np.asarray(v), dtype=torch.float64), n_modes).numpy()


def _with(cfg: DictConfig, **env_overrides) -> DictConfig:
    cfg = OmegaConf.create(OmegaConf.to_container(cfg))
    for key, value in env_overrides.items():
        cfg.env[key] = value
    return cfg


def make_controller(name: str, cfg: DictConfig, actor=None, action_weight: float = 1.0,
                    process_noise: float = 1e-4, gain: float = 1.0):
    """A controller for the target of ``cfg``, on its plant (its size keys included). LQG's filter
    assumes the sensor noise std of the recipe's env, at least 0.01 (a filter designed for exact
    sensors trusts them too much); ``gain`` is the proportional controller's :math:`k`."""
    if name == "ddpg":
        if actor is None:
            raise ValueError("controller 'ddpg' needs the actor of a policy file")
        return actor
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; valid: {', '.join(CONTROLLERS)}")
    e = cfg.env
    options = system_options(cfg)["env"]   # the size keys of a line, every plane key of a box (lists as tuples)
    plant = (e.system, e.target, e.control_interval, e.scheme, e.actuator_normalisation, e.action_bound,
             tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in options.items())))
    if name == "none":
        return ZeroPolicy(_plant_env(plant).actuators.n_actuators if get_system(e.system).plane else e.n_actuators)
    if name == "proportional":
        return _proportional(plant, gain)
    if name == "lqg" and get_system(e.system).plane:
        raise ValueError(f"law 'lqg' is not built on a box (system {e.system}): its linear model there is a "
                         "Galerkin truncation for full-state LQR (law 'lqr')")
    return _linear_controller(name, plant, action_weight, process_noise, max(e.sensor_noise, 0.01))


def _plant_env(plant):
    system, target, control_interval, scheme, normalisation, bound, size = plant
    size = dict(size)
    grid = size if get_system(system).plane else {k: v for k, v in size.items() if k in ("L", "N")}
    state = get_system(system).target_state(target, **grid)
    return get_system(system).env_class(target=target, control_interval=control_interval, scheme=scheme,
                                        actuator_normalisation=normalisation, action_bound=bound,
                                        initial=FixedState(state), **size)


def _proportional(plant, gain):
    env = _plant_env(plant)
    sensor_target = env.sensors(env.target).to(torch.float32).cpu()
    return ProportionalPolicy(sensor_target, gain, env.action_bound, n_actuators=env.actuators.n_actuators)


@functools.lru_cache(maxsize=64)
def _linear_controller(name, plant, action_weight, process_noise, sensor_noise):
    """Riccati solutions are the slow part (0.3 s each at N = 64; 1-3 s on a 64 x 64 box, whose model is
    the Galerkin truncation of :meth:`LinearModel.from_env`): one controller per plant and weights."""
    model = LinearModel.from_env(_plant_env(plant))
    if name == "lqr":
        return LQRPolicy(model, action_weight)
    return LQGPolicy(model, action_weight, process_noise, sensor_noise=sensor_noise)


#: The feedback laws of :func:`feedback_reference`, with the parameter each tunes on the validation bank.
FEEDBACK_LAWS = {"proportional": "gain", "lqr": "action_weight", "lqg": "action_weight", "none": None}


def feedback_reference(cfg: DictConfig, law: str, n: int = 128, values=(1.0,), tune_n: int | None = None,
                       t_end: float | None = None, log=None) -> dict:
    """A feedback law on the recipe's plant from the ``n`` evaluation starts, in the format of the
    references that ``ks-torchrl reference`` combines (``time_to_target`` per start, ``within``,
    ``reached``), with the evaluation protocol's figures (held successes, final distances, actuation).

    ``law``: ``proportional`` (each actuator against its own sensor, :class:`ProportionalPolicy`;
    ``values`` its gains), ``lqr``/``lqg`` (``values`` their action weights) or ``none``. With several
    values, each runs on ``tune_n`` starts of the validation bank (default ``eval.validation_n``) and
    the one with the most held successes, then the earliest median time, runs on the evaluation
    starts: a tuned reference, never tuned on the starts it is scored on. ``t_end``: time units from
    each start (default: the recipe's ``eval.t_end``). A local recipe's plant is
    run by the dense interface (the controllers read every sensor and write every actuator).

    Examples:
        >>> from ks_torchrl.pipeline.config import load_config
        >>> r = feedback_reference(load_config("E2"), "proportional", n=2, values=(0.5, 1.0), tune_n=2, t_end=5.0)
        >>> sorted(r["tuning"][0]), len(r["time_to_target"]), r["law"]
        (['gain', 'successes', 'time_median'], 2, 'proportional')
    """
    if law not in FEEDBACK_LAWS:
        raise ValueError(f"unknown feedback law {law!r}; valid: {', '.join(FEEDBACK_LAWS)}")
    values = [float(v) for v in values]
    if not values or (FEEDBACK_LAWS[law] is None and values != [1.0]):
        raise ValueError(f"law={law} takes no parameter, got {values}" if values else "no value to tune")
    cfg = OmegaConf.create(OmegaConf.to_container(cfg))
    cfg.network.actor = "dense"   # the plant's own interface: every sensor in, every actuator out
    param = FEEDBACK_LAWS[law]
    build = lambda v: make_controller(law, cfg, **({param: v} if param else {}))  # noqa: E731
    t0, tuning = time.perf_counter(), []
    if len(values) > 1:
        for v in values:
            r = evaluate_policy(cfg, build(v), n=tune_n or cfg.eval.validation_n, t_end=t_end,
                                bank_seed=VALIDATION_BANK_SEED, seed=777)
            tuning.append({param: v, "successes": r["successes"], "time_median": r["time_median"]})
            if log is not None:
                log(f"{law} {param}={v:g}: validation {r['successes']}/{r['n']} held within "
                    f"{cfg.eval.success_within:g}, median time {r['time_median']}")
        best = max(tuning, key=lambda t: (t["successes"], -(t["time_median"] if t["time_median"] is not None
                                                             else float("inf"))))
        chosen = best[param]
    else:
        chosen = values[0]
    r = evaluate_policy(cfg, build(chosen), n=n, t_end=t_end)
    times = r["time_to_target"]
    within = cfg.eval.success_within
    return {"target": cfg.env.target, "n": n, "law": law, **({param: chosen} if param else {}), "tuning": tuning,
            "time_to_target": times, "within": sum(t is not None and t <= within for t in times),
            "reached": sum(t is not None for t in times), "successes": r["successes"],
            "final_distance": r["final_distance"], "final_distance_mean": r["final_distance_mean"],
            "actuation_energy": r["actuation_energy"], "wall_s": time.perf_counter() - t0,
            **{k: r[k] for k in ("dissipation_ratio", "actuation_power") if k in r}}   # a flow in a box's


def uncontrolled(t_end: float = 3000.0, seed: int = 0, every: float = 0.5) -> dict:
    """Paper Fig. 3: E0 plus Gaussian noise of amplitude 1e-4, uncontrolled for ``t_end``."""
    solver = ks_solver()
    gen = torch.Generator().manual_seed(seed)
    v0 = PerturbedState(torch.zeros(solver.grid.N, dtype=torch.float64), 1e-4).sample(1, gen)[0]
    stride = max(1, int(round(every / solver.dt)))
    states = solver.trajectory(v0, int(round(t_end / solver.dt)), every=stride).numpy()
    sols = solutions.load()
    return {"time": np.arange(len(states)) * stride * solver.dt, "x": solver.grid.x.cpu().numpy(),
            "state": states, "fourier": fourier_moduli(states),
            "solutions": {k: sols[k][0] for k in PHASE_SPACE_NAMES}}


def closed_loop(policy_file, controller: str = "ddpg", n: int = 15, t_on: float = 20.0,
                t_end: float = 100.0, initial=None, seed: int = 12345, **cfg_env) -> dict:
    """Paper Fig. 4-5: control off until ``t_on``, then ``controller`` for the policy's target.

    Returns :func:`run_policy`'s arrays (``distance``, ``value`` for DDPG, ``state``, ``time``,
    ``fourier``) and :func:`summarise`'s statistics under ``"summary"``.
    """
    cfg, actor, critic = load_policy(policy_file)
    if cfg_env:
        cfg = _with(cfg, **cfg_env)
    policy = make_controller(controller, cfg, actor)
    res = run_policy(cfg, policy, n, t_on + t_end, seed=seed, initial=initial,
                     critic=critic if controller == "ddpg" else None, control_from=t_on)
    summary = summarise(res, cfg.eval, control_from=t_on)
    res = {k: v.numpy() if torch.is_tensor(v) else v for k, v in res.items()}
    res["fourier"], res["summary"] = fourier_moduli(res["state"]), summary
    res["target"], res["controller"], res["t_on"], res["system"] = cfg.env.target, controller, t_on, cfg.env.system
    return res


def at_size(policy_file, plant: str | None = None, n: int = 1, t_on: float = 20.0, t_end: float = 100.0,
            seed: int = 12345) -> dict:
    """A local policy on ``plant`` (another recipe's plant, its ``env`` section, as ``evaluate
    plant=``; default: the policy's own), switched on at ``t_on`` for ``t_end`` time units, beside
    the same starts uncontrolled.

    Returns ``{"none": ..., "ddpg": ...}``, each :func:`run_policy`'s arrays with
    :func:`summarise`'s statistics under ``"summary"``, and the plant's ``L``, ``n_actuators``,
    ``target`` and ``plant``.
    """
    cfg, actor, _ = load_policy(policy_file, None, plant)
    dense = OmegaConf.create(OmegaConf.to_container(cfg))
    dense.network.actor = "dense"   # zero actuation by the plant's own interface (no agents' keys)
    out = {}
    for name, c in (("none", dense), ("ddpg", cfg)):
        res = run_policy(c, make_controller(name, c, actor), n, t_on + t_end, seed=seed, control_from=t_on)
        summary = summarise(res, cfg.eval, control_from=t_on)
        out[name] = {k: v.numpy() if torch.is_tensor(v) else v for k, v in res.items()} | {"summary": summary}
    out |= {"t_on": t_on, "L": float(cfg.env.L), "n_actuators": int(cfg.env.n_actuators), "target": cfg.env.target,
            "plant": plant or Path(str(policy_file)).stem}
    return out


def transition(start: str, policy_file, t_on: float = 20.0, t_end: float = 80.0, noise: float = 1e-6) -> dict:
    """Paper Fig. 4 transitions: start on solution ``start``; the policy's target from ``t_on``."""
    state = torch.from_numpy(solutions.load()[start][0])
    initial = PerturbedState(state, noise) if noise > 0 else FixedState(state)
    res = closed_loop(policy_file, n=1, t_on=t_on, t_end=t_end, initial=initial)
    res["start"] = start
    return res


def robustness(policy_file, n: int = 10, t_end: float = 100.0, rms: float = 1.0, max_mode: int = 8,
               seed: int = 2024) -> dict:
    """Paper Fig. 6: the policy from ``n`` random smooth states (modes 1..``max_mode``, RMS
    ``rms``, about the attractor's size), control on from t = 0; time each takes to reach it."""
    initial = PerturbedState(torch.zeros(64, dtype=torch.float64), rms, max_mode=max_mode)
    return closed_loop(policy_file, n=n, t_on=0.0, t_end=t_end, initial=initial, seed=seed)


def compare(policy_file, controllers=COMPARED, n: int = 15, t_on: float = 20.0, t_end: float = 100.0) -> dict:
    """Every controller on the same initial conditions; ``{controller: closed_loop result}``."""
    return {c: closed_loop(policy_file, c, n=n, t_on=t_on, t_end=t_end) for c in controllers}


def time_to_target_study(policy_file, controllers=("ddpg", "lqr", "lqg"), n: int = 128, t_end: float = 100.0,
                         reference=None) -> dict:
    """Per-start times to target of each controller from the same ``n`` evaluation starts, control
    on from t = 0 (the protocol of ``ks-torchrl evaluate``): ``{controller: summary}``.

    ``reference``: the JSON of ``ks-torchrl optimal`` from the same starts (same target and
    ``n``), added as controller ``"reference"`` (its first-hit times; open loop, full knowledge).
    """
    out = {c: closed_loop(policy_file, c, n=n, t_on=0.0, t_end=t_end)["summary"] for c in controllers}
    if reference is not None:
        ref = json.loads(Path(reference).read_text())
        target = load_policy(policy_file)[0].env.target
        if ref.get("n") != n or ref.get("target") != target:
            raise ValueError(f"reference {reference} is for target {ref.get('target')!r} with n={ref.get('n')}, "
                             f"not {target!r} with n={n}: the starts would differ")
        out["reference"] = {"n": n, "time_to_target": ref["time_to_target"],
                            "successes": int(ref["within"]), "horizon": ref.get("horizon")}
    return out


def noise_delay_study(policy_file, controllers=("ddpg", "lqr", "lqg"), noise=(0.0, 0.01, 0.05, 0.1, 0.2),
                      delay=(0, 1, 2, 3, 4), n: int = 15, t_end: float = 100.0) -> dict:
    """Success rate and time to target against sensor-noise std and observation delay (steps)."""
    out = {"noise": {"levels": list(noise)}, "delay": {"levels": list(delay)}}
    for c in controllers:
        out["noise"][c] = [closed_loop(policy_file, c, n=n, t_on=0.0, t_end=t_end, sensor_noise=float(s))["summary"]
                           for s in noise]
        out["delay"][c] = [closed_loop(policy_file, c, n=n, t_on=0.0, t_end=t_end, observation_delay=int(k))["summary"]
                           for k in delay]
    return out


__all__ = ["COMPARED", "CONTROLLERS", "FEEDBACK_LAWS", "ZeroPolicy", "closed_loop", "compare", "feedback_reference",
           "fourier_moduli", "make_controller", "noise_delay_study", "robustness", "transition", "uncontrolled"]
