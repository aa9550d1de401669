r"""Evaluation protocol: the deterministic policy from held-out attractor states.

``n`` plants start from states of the evaluation attractor bank (runs disjoint from the
training bank) and are controlled for ``t_end`` time units, with the observation pipeline of
the recipe (noise, delay, history) and no exploration noise. :math:`d(t)` is the RMS distance
to the target; a run *succeeds* when :math:`d` falls below ``success_distance`` (0.1) within
``success_within`` (20) time units and stays below it until the end. ``time_to_target`` is the
time from which it stays below (``None`` for a failure).

In a box (a ``plane`` system, Kolmogorov flow) the result also holds two figures of the flow,
means over the starts and the control steps (:func:`plane_figures`): ``dissipation_ratio``,
:math:`D(\omega)/D_L` with :math:`D = \nu\langle\omega^2\rangle`, and ``actuation_power``, the
kinetic energy the actuators' vorticity sources put into the flow per unit time and area.
"""
from __future__ import annotations

import math

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictModuleBase

from ..agents.ddpg import make_actor_critic
from ..envs.make import make_env
from ..envs.systems import PLANE_KEYS, SIZE_KEYS, get_system
from .checkpoint import POLICY_FORMAT, load_checked
from .config import load_config, policy_file, saved_config, shipped_policy
from .schema import EnvConfig, check_local


def hit_times(distance: torch.Tensor, times: torch.Tensor, threshold: float) -> list:
    """Per run (rows of ``distance``), the first time from which ``distance < threshold`` holds to the end."""
    out = []
    below = distance < threshold
    for row in below:
        if not bool(row[-1]):
            out.append(None)
            continue
        above = torch.nonzero(~row).reshape(-1)
        first = 0 if above.numel() == 0 else int(above[-1]) + 1
        out.append(float(times[first]))
    return out


@torch.no_grad()
def run_policy(cfg: DictConfig, policy, n: int, t_end: float, seed: int = 12345, initial=None,
               critic=None, env=None, bank_seed: int | None = None, control_from: float = 0.0, keep=()) -> dict:
    """Closed-loop runs; returns distances, actions, values (if ``critic``) and times, all per control step,
    and ``"start"``: the ``(n, N)`` float64 states the plants started from (after the env's reset).

    ``initial``: an :class:`~ks_torchrl.plant.initial.InitialCondition` for the starts (e.g. a
    :class:`~ks_torchrl.plant.initial.StateList` of the user's own states) instead of the attractor
    bank ``bank_seed``.

    ``control_from``: the actuation is zero before this time (the paper switches control on at
    t = 20); the policy still runs, so recurrent estimators start at the switch (see
    :class:`SwitchOn`). A policy with a ``make_tensordict_primer`` method (LQG, TorchRL's
    recurrent modules) gets its primer appended to the env. ``keep``: further keys of the
    rollout to return, per control step (e.g. an estimator's ``"estimate"``). In a box, also
    ``"dissipation_ratio"`` and ``"actuation_power"`` per start and control step (:func:`plane_figures`).
    """
    if env is None:
        env = make_env(cfg, batch=n, train=False, initial=initial, seed=seed, include_state=True,
                       divergence_threshold=1e6, bank_seed=bank_seed)
        control_dt = env.base_env.control_dt
        steps = int(math.ceil(t_end / control_dt))
        env.base_env.horizon = steps + 1   # no truncation before t_end
    else:
        control_dt = env.base_env.control_dt
        steps = int(math.ceil(t_end / control_dt))
    if hasattr(policy, "make_tensordict_primer"):   # unless the env has its memory already (make_env's primer)
        primer = policy.make_tensordict_primer()
        if not set(primer.primers.keys(True, True)) <= set(env.observation_spec.keys(True, True)):
            env = env.append_transform(primer)
    if control_from > 0:
        policy = SwitchOn(policy, int(round(control_from / control_dt)))
    td = env.reset()
    start = env.base_env.state.to("cpu", torch.float64)   # the starts, before the transforms cast "state"
    d0 = td["distance"].clone()
    traj = env.rollout(steps, policy, tensordict=td, auto_reset=False, break_when_any_done=False)
    distance = torch.cat([d0, traj["next", "distance"][..., 0]], dim=1)
    # a local policy's action is its agents' (one per actuator): the plant's amplitudes
    action = traj["action"] if "action" in traj.keys() else traj["agents", "action"][..., 0]
    out = {"distance": distance, "action": action, "time": torch.arange(steps + 1) * control_dt,
           "state": torch.cat([traj["state"][:, :1], traj["next", "state"]], dim=1),
           "observation": traj["observation"], "x": env.base_env.solver.grid.x.cpu(), "start": start}
    out.update({key: traj[key] for key in keep})
    if get_system(cfg.env.system).plane:
        out.update(plane_figures(env.base_env.plant, out["state"], action))
    if critic is not None:
        out["value"] = critic(traj.select(*critic.in_keys).clone())["state_action_value"][..., 0]
    return out


def source_power(grid, w: torch.Tensor, sources: torch.Tensor) -> torch.Tensor:
    r"""The rate at which each vorticity source ``sources`` ``(m, N_y, N_x)`` puts kinetic energy into the
    flow of vorticity ``w`` ``(*batch, N_y, N_x)``, per unit area and unit amplitude, ``(*batch, m)``.

    A vorticity source :math:`g` (:math:`\omega_t = \dots + g`) changes
    :math:`E = \tfrac12\langle|\mathbf u|^2\rangle = \tfrac12\langle\psi\,\omega\rangle` (by parts, with
    :math:`-\Delta\psi = \omega`) at the rate :math:`\langle\psi\, g\rangle = \langle\mathbf u\cdot\mathbf u_g\rangle`,
    :math:`\mathbf u_g` the zero-mean solenoidal velocity of vorticity :math:`g`: the power of a body force
    of curl :math:`g` (any other differs by a gradient, which does no work on an incompressible flow).
    For the Kolmogorov forcing :math:`f` it is the ``input_power`` :math:`\chi\langle u\sin(ny)\rangle`.
    Computed as :math:`\langle\omega\,(-\Delta)^{-1} g\rangle` (:math:`-\Delta` self-adjoint): one product
    with the sources' streamfunctions, no transform of ``w``.
    """
    k2 = grid.wavenumber_squared.to(sources.device).clone()
    k2[0, 0] = math.inf   # the mean: no flow
    psi = grid.ifft(grid.fft(sources.to(torch.float64)) / k2).to(w)   # -Laplace psi = source
    return w.flatten(-2) @ psi.flatten(1).T / grid.n_points


def plane_figures(plant, state: torch.Tensor, action: torch.Tensor) -> dict:
    r"""Per start and control step, the dissipation ratio and the actuation power of a closed-loop run
    in a box: ``state`` ``(n, K + 1, N_y N_x)`` (as :func:`run_policy` returns it, float32), ``action``
    ``(n, K, m)`` the amplitudes applied from the first ``K`` states (clipped to the bound, as the env does).

    ``"dissipation_ratio"`` ``(n, K + 1)``: :math:`D(\omega_k)/D_L`, :math:`D = \nu\langle\omega^2\rangle` the
    flow's ``dissipation``, :math:`D_L` the laminar state's (1 there, about 0.09 on the uncontrolled
    attractor at Re = 40). ``"actuation_power"`` ``(n, K)``:
    :math:`P_k = \sum_i a_{k,i}\langle\mathbf u(\omega_k)\cdot\mathbf u_{\phi_i}\rangle` (:func:`source_power`
    of the actuators' shapes :math:`\phi_i`), the energy input rate at the start of each control
    interval, signed (negative where the actuators take energy out). Computed in float64, one start
    at a time, from the float32 states the rollout kept (relative error about 1e-7).
    """
    pde, grid = plant.solver.pde, plant.solver.grid
    shapes = plant.actuators.shapes.to("cpu", torch.float64)
    a = action.to("cpu", torch.float64).clamp(-plant.action_bound, plant.action_bound)
    ratio, power = [], []
    for i in range(state.shape[0]):    # one start at a time: a float64 copy of one run, not of all
        w = state[i].to("cpu", torch.float64).reshape(-1, *grid.shape)
        ratio.append(pde.dissipation(w, grid) / pde.laminar_dissipation())
        power.append((source_power(grid, w[:-1], shapes) * a[i]).sum(-1))
    return {"dissipation_ratio": torch.stack(ratio), "actuation_power": torch.stack(power)}


class SwitchOn(TensorDictModuleBase):
    """``policy`` with its outputs zeroed while ``step_count < start_step``: the controller is off.

    Every output is zeroed, not only the action, so an estimator state (LQG) is still at its
    initial value when the controller starts, as for a controller switched on at that time.
    """

    def __init__(self, policy, start_step: int):
        super().__init__()
        self.policy, self.start_step = policy, int(start_step)
        self.in_keys = list(dict.fromkeys([*policy.in_keys, "step_count"]))
        self.out_keys = list(policy.out_keys)

    def forward(self, td):
        off = td.get("step_count") < self.start_step          # (*batch, 1)
        td = self.policy(td)
        for key in self.out_keys:
            value = td.get(key)
            mask = off.reshape(*off.shape[:-1], *([1] * (value.dim() - off.dim() + 1)))
            td.set(key, torch.where(mask, torch.zeros_like(value), value))
        return td


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    r"""Wilson score interval of a success rate (95 % by default): for ``successes`` out of ``n``,
    :math:`\frac{\hat p + z^2/2n \pm z\sqrt{\hat p(1-\hat p)/n + z^2/4n^2}}{1 + z^2/n}`.

    Unlike the normal approximation it stays inside [0, 1] and is not empty at 0 or n successes.
    """
    if n <= 0:
        raise ValueError(f"n must be positive, got {n!r}")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, {n}], got {successes!r}")
    p = successes / n
    centre = p + z * z / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    denom = 1 + z * z / n
    return max(0.0, (centre - half) / denom), min(1.0, (centre + half) / denom)


def summarise(res: dict, ev, control_from: float = 0.0) -> dict:
    r"""Success statistics of a :func:`run_policy` result under the recipe's ``eval`` settings ``ev``.

    Times are measured from ``control_from`` (the switch-on); ``reached`` counts runs that end
    below ``success_distance`` whatever the time; ``actuation_energy`` is the mean over control
    steps of :math:`\sum_i a_i^2`. In a box (``res`` with :func:`plane_figures`' keys), also their
    means over the starts and the control steps from ``control_from``: ``dissipation_ratio`` (the
    states at the steps, the last included) and ``actuation_power``.
    """
    time = res["time"]
    start = int(round(control_from / float(time[1] - time[0])))
    hits = hit_times(res["distance"][:, start:], time[start:] - time[start], ev.success_distance)
    success = [h is not None and h <= ev.success_within for h in hits]
    reached = sorted(h for h in hits if h is not None)
    action = res["action"][:, start:]
    final = res["distance"][:, -1]
    plane = {key: float(res[key][:, start:].mean()) for key in ("dissipation_ratio", "actuation_power")
             if key in res}
    return {
        "n": len(hits), "successes": int(sum(success)), "success_rate": sum(success) / len(hits),
        "success_rate_ci95": list(wilson_interval(int(sum(success)), len(hits))),
        "time_to_target": hits, "reached": len(reached),
        "time_median": reached[len(reached) // 2] if reached else None,
        "time_worst": reached[-1] if reached else None,
        "final_distance": final.tolist(), "final_distance_mean": float(final.mean()),
        "mean_action_norm": float(action.norm(dim=-1).mean()),
        "actuation_energy": float(action.pow(2).sum(-1).mean()), **plane,
    }


def evaluate_policy(cfg: DictConfig, actor, n: int | None = None, t_end: float | None = None,
                    seed: int = 12345, bank_seed: int | None = None, initial=None,
                    return_starts: bool = False) -> dict:
    """The evaluation protocol (module docstring) on ``n`` starts: of the attractor bank ``bank_seed``
    (the evaluation bank by default) or, with ``initial`` (an
    :class:`~ks_torchrl.plant.initial.InitialCondition`, e.g. a
    :class:`~ks_torchrl.plant.initial.StateList`), of that sampler; same ``t_end`` and success criteria.

    ``return_starts``: the result also holds ``"starts"``, the ``(n, N)`` float64 tensor of the
    states the runs started from (not JSON; ``StateList(result["starts"])`` replays them).

    Examples:
        The shipped E2 policy from 4 starts of the evaluation bank, for 40 time units:

        >>> cfg, actor, _ = load_policy("E2")
        >>> result = evaluate_policy(cfg, actor, n=4, t_end=40.0)
        >>> result["n"], result["t_end"], result["success_rate"] == result["successes"] / 4
        (4, 40.0, True)
        >>> sorted(result)
        ['actuation_energy', 'final_distance', 'final_distance_mean', 'mean_action_norm', 'n', 'reached',
         'success_rate', 'success_rate_ci95', 'successes', 't_end', 'target', 'time_median', 'time_to_target',
         'time_worst']
    """
    ev = cfg.eval
    n = ev.n if n is None else n
    t_end = ev.t_end if t_end is None else t_end
    if not (isinstance(n, int) and n > 0):
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if not t_end > 0:
        raise ValueError(f"t_end must be positive, got {t_end!r}")
    res = run_policy(cfg, actor, n, t_end, seed=seed, initial=initial, bank_seed=bank_seed)
    out = {"target": cfg.env.target, "t_end": float(res["time"][-1]), **summarise(res, ev)}
    if return_starts:
        out["starts"] = res["start"]
    return out


def validation_score(cfg: DictConfig, actor, bank_seed: int) -> tuple:
    """The deterministic policy on ``eval.validation_n`` starts of the validation bank:
    ``(score, metrics)`` with ``score = (successes, -mean final distance)``, higher is better."""
    res = evaluate_policy(cfg, actor, n=cfg.eval.validation_n, bank_seed=bank_seed, seed=777)
    return (res["successes"], -res["final_distance_mean"]), \
        {"val/successes": res["successes"], "val/final_distance": res["final_distance_mean"]}




def load_policy(path, target: str | None = None, plant: str | None = None):
    """``(cfg, actor, critic)`` from a policy file, a training checkpoint, or a shipped policy's
    target name (``"E2"``).

    ``cfg`` is the recipe the policy was trained with; ``target`` runs the policy for another
    target of its system; ``plant`` (a recipe's name) on that recipe's plant:
    the plant's keys (:data:`PLANT_KEYS`), the actor rebuilt for the plant's actuators with the same
    weights (a local policy, ``network.actor=local``; a dense actor of another size is refused). The
    actor is a TorchRL module from ``"observation"`` (the recipe's frame history) to ``"action"``
    (a local one: the agents' keys), in eval mode.

    Examples:
        >>> cfg, actor, critic = load_policy("E2")
        >>> cfg.env.target, cfg.env.frame_stack, actor.in_keys, actor.out_keys
        ('E2', 8, ['observation'], ['action'])
        >>> load_policy("E2", target="E4")
        Traceback (most recent call last):
        ...
        ValueError: unknown target 'E4' for system 'ks'; valid: E0, E1, E2, E3
    """
    path = policy_file(path) or path
    ckpt = load_checked(path, POLICY_FORMAT, required=("config", "actor", "critic"))
    cfg = saved_config(ckpt["config"])
    if target is not None:
        valid = get_system(cfg.env.system).targets
        if target not in valid:
            raise ValueError(f"unknown target {target!r} for system {cfg.env.system!r}; valid: {', '.join(valid)}")
    if target is not None and target != cfg.env.target:
        OmegaConf.set_readonly(cfg, False)
        cfg.env.target = target
    trained = dict(cfg.env)
    if plant is not None:
        cfg = on_plant(cfg, plant)
    env = make_env(cfg, batch=1, train=False)
    actor, critic = make_actor_critic(cfg, env)
    try:
        actor.load_state_dict(ckpt["actor"])
        critic.load_state_dict(ckpt["critic"])
    except RuntimeError as err:
        if plant is not None:
            raise ValueError(f"plant={plant}: the policy's {cfg.network.actor} actor was trained for "
                             f"{trained['n_actuators']} actuators and {trained['n_sensors']} sensors, the plant has "
                             f"{cfg.env.n_actuators} and {cfg.env.n_sensors}: only a local policy "
                             "(network.actor=local) runs at another size") from None
        raise RuntimeError(f"{path}: weights do not fit the networks of its recipe: {err}") from None
    return cfg, actor.eval(), critic.eval()


#: What ``plant=<recipe>`` takes from that recipe's ``env`` section: the plant (its size keys, and a
#: flow in a box's plane keys); the rest (batch, episodes, rewards, the frame history the actor
#: reads) stays the policy's.
PLANT_KEYS = ("system", "target", "control_interval", "actuator_normalisation", "action_bound", "scheme", *SIZE_KEYS,
              *PLANE_KEYS)


def on_plant(cfg: DictConfig, plant: str) -> DictConfig:
    """The policy's recipe ``cfg`` on the recipe ``plant``'s plant (:data:`PLANT_KEYS` of its ``env``
    section), its ``env`` section checked as a recipe's is."""
    other = load_config(plant)
    # it trains nothing there: the training's reflections (of the paper's layout only) are off
    cfg = OmegaConf.merge(cfg, {"env": {k: other.env[k] for k in PLANT_KEYS}, "buffer": {"reflect": 0.0},
                                "distill": {"reflect": 0.0}})
    EnvConfig.check(cfg.env, cfg)
    check_local(cfg.network, cfg)
    return cfg


__all__ = ["SwitchOn", "evaluate_policy", "PLANT_KEYS", "hit_times", "load_policy", "on_plant", "plane_figures",
           "run_policy", "source_power", "summarise", "validation_score", "wilson_interval"]
