r"""Receding-horizon control (MPC) with the full state, through the plant's differentiable closed
loop. It uses the model: the solver's exact dynamics and gradients, and the true state.

At each control step, from the current state :math:`v`, it optimises the next ``horizon`` time
units of actuation :math:`a_k = b\tanh\theta_k` (:math:`|a| \le b`, the plant's bound) by Adam on
an objective of :mod:`~ks_torchrl.plant.objectives` (``soft_time`` by default: the minimum-time
surrogate) of the distances along :func:`~ks_torchrl.plant.closed_loop`, and applies the first
action. The next step starts from the previous plan shifted by one control step (its last action
repeated), so a few iterations per step refine a plan that the first step optimised at length.
Batched: the starts of a batch are optimised together, each with its own plan (the objective is
a mean over the batch, and Adam's step is per element, so the plans do not interact).

It is a TorchRL policy module (``"state"`` -> ``"action"``), so the evaluation harness, the
figures and the per-start times treat it as any controller; and it is a reference: closed-loop
full knowledge, which can leave any learned policy's basin.

Written here because no library in the stack does gradient-based MPC through a ``torch`` PDE
solver; it is the optimiser of :mod:`ks_torchrl.analysis.optimal` moved into the loop.
"""
from __future__ import annotations

import math
import time

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..plant import Plant, closed_loop, objective


class MPC(TensorDictModuleBase):
    """Full-state receding-horizon controller on ``plant``.

    ``horizon``: time units planned ahead; ``iters``: Adam iterations per control step on the
    shifted plan; ``first_iters``: iterations of the first step's plan (from zero actuation);
    ``objective``, ``success_distance``, ``tau``: as in :mod:`~ks_torchrl.plant.objectives`;
    ``log``: a callable that gets a progress line every ``log_every`` control steps.
    A batch of another size, or ``reset()``, starts a new plan. ``stats`` counts the control
    steps, the iterations, the non-finite iterations skipped (every row's prediction blew up), the
    row-iterations without a gradient (a row whose prediction blew up, while the others move) and
    the seconds spent.

    Examples:
        >>> from ks_torchrl.envs import KuramotoSivashinskyEnv, PerturbedState, get_system
        >>> near = PerturbedState(get_system("ks").target_state("E2"), amplitude=0.2, max_mode=8)
        >>> env = KuramotoSivashinskyEnv(target="E2", batch_size=[2], initial=near, actuator_normalisation="variance")
        >>> mpc = MPC(env.plant, horizon=1.0, iters=2, first_iters=5)
        >>> td = env.rollout(3, mpc)
        >>> td["action"].shape, mpc.stats["steps"]
        (torch.Size([2, 3, 4]), 3)
    """

    def __init__(self, plant: Plant, horizon: float = 5.0, iters: int = 5, first_iters: int = 100, lr: float = 0.05,
                 objective: str = "soft_time", success_distance: float = 0.1, tau: float = 0.25,
                 state_key: str = "state", log=None, log_every: int = 20):
        super().__init__()
        for name, value in (("horizon", horizon), ("first_iters", first_iters), ("lr", lr), ("tau", tau)):
            if not value > 0:
                raise ValueError(f"MPC: {name}={value!r} must be positive")
        if not (isinstance(iters, int) and iters >= 0):
            raise ValueError(f"MPC: iters={iters!r} must be a non-negative integer")
        self.in_keys, self.out_keys = [state_key], ["action"]
        self.plant = plant
        self.steps = int(math.ceil(horizon / plant.control_dt))
        self.iters, self.first_iters, self.lr = int(iters), int(first_iters), float(lr)
        self.objective_name, self.success_distance, self.tau = objective, float(success_distance), float(tau)
        self.log, self.log_every = log, max(1, int(log_every))
        self._objective(torch.ones(1, 1))   # an unknown objective is named before any step
        self.reset()

    def reset(self) -> None:
        self.plan = None
        self.stats = {"steps": 0, "iterations": 0, "skipped": 0, "rows_skipped": 0, "seconds": 0.0}

    def _objective(self, d: torch.Tensor) -> torch.Tensor:
        return objective(self.objective_name, d, self.success_distance, self.tau)

    def optimise(self, state: torch.Tensor, theta: torch.Tensor, iters: int) -> torch.Tensor:
        """``iters`` Adam iterations on the plan ``theta`` ``(B, steps, n_actuators)`` from ``state``."""
        theta = theta.detach().clone().requires_grad_(True)
        opt = torch.optim.Adam([theta], lr=self.lr)
        bound = self.plant.action_bound
        for _ in range(iters):
            d = closed_loop(self.plant, state, self.steps, actions=bound * torch.tanh(theta), grad=True).distances[:, 1:]
            loss = self._objective(d)
            opt.zero_grad()
            if torch.isfinite(loss):
                loss.backward()
            else:   # rows are independent: a row whose prediction blew up is left out of the mean
                finite = torch.isfinite(d).all(-1)
                if finite.any():
                    self._objective(d[finite]).backward()
            grad = theta.grad
            bad = None if grad is None else ~torch.isfinite(grad).flatten(1).all(-1)
            if grad is None or bool(bad.all()):
                self.stats["skipped"] += 1   # every prediction blew up: this iteration changes nothing
                continue
            if bool(bad.any()):   # those rows get no gradient this iteration (the others move)
                grad[bad] = 0.0
                self.stats["rows_skipped"] += int(bad.sum())
            opt.step()
            self.stats["iterations"] += 1
        return theta.detach()

    def act(self, state: torch.Tensor) -> torch.Tensor:
        """The first action of the plan re-optimised from ``state`` ``(B, N)``, in the plant's dtype
        (a batch of another size starts a new plan)."""
        t0 = time.perf_counter()
        state = state.to(self.plant.dtype).reshape(-1, *self.plant.state_shape)
        if self.plan is None or self.plan.shape[0] != state.shape[0]:
            theta = torch.zeros(state.shape[0], self.steps, self.plant.n_actuators, dtype=self.plant.dtype,
                                device=state.device)
            iters = self.first_iters
        else:   # the previous plan, shifted by the control step just taken
            theta, iters = torch.cat([self.plan[:, 1:], self.plan[:, -1:]], dim=1), self.iters
        with torch.enable_grad():
            self.plan = self.optimise(state, theta, iters)
        self.stats["steps"] += 1
        self.stats["seconds"] += time.perf_counter() - t0
        if self.log is not None and self.stats["steps"] % self.log_every == 0:
            d = self.plant.distance(state)[..., 0]
            self.log(f"MPC step {self.stats['steps']}: {float((d < self.success_distance).float().mean()):.0%} of the "
                     f"batch below {self.success_distance:g}, {self.stats['seconds'] / self.stats['steps']:.2f} s a step")
        return self.plant.action_bound * torch.tanh(self.plan[:, 0])

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        action = self.act(td.get(self.in_keys[0]))
        td.set("action", action.to(torch.float32).reshape(*td.batch_size, self.plant.n_actuators))
        return td


__all__ = ["MPC"]
