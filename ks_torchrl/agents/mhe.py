r"""Moving-horizon estimation (MHE) of the state from the sensors, and the full-state MPC on its
estimate: an output-feedback controller that sees only the 4 sensors and knows the model.

At control step :math:`k` the estimator holds the readings :math:`y_{j..k}` and the actions
:math:`a_{j..k-1}` of the last ``window`` time units (:math:`j = \max(0, k - W)`) and fits the
state :math:`\hat v_j` at the window's start through the differentiable plant,

.. math:: \min_{\hat v_j}\ \frac{1}{W+1}\sum_{i=j}^{k} \big|S(\Phi^{i-j}(\hat v_j; a))- y_i\big|^2
          + \mu\,|\hat v_j - \hat v_j^{-}|^2 / N,

by ``iters`` Adam iterations a step, their rate falling geometrically from ``lr`` to
``lr * final_lr_ratio`` (a fresh Adam moves every value by about its rate at first, so a
constant rate would leave the estimate that far from the fit) (:math:`S` the sensors, :math:`\Phi` the plant's control
steps under the applied actions, :math:`\hat v_j^{-}` the previous fit advanced one step: the
arrival cost, off by default). The fit is warm-started: when the window slides, the previous
window-start estimate is advanced one control step. Its estimate of the current state is the
fitted start rolled through the window.

The fit has local minima from a cold start (a probe: 22 % of fits from an unrelated attractor
state come within 0.1 after 5 time units). So while the window fills, every row also tracks
``candidates`` states (e.g. attractor states of the training bank) under the same actions, with
their accumulated sensor residuals; where a candidate explains the readings so far better than
the current fit, the fit restarts from it.

Written here because no library in the stack does moving-horizon estimation through a ``torch``
PDE solver; it uses the one plant and its open-loop rollout (:meth:`~ks_torchrl.plant.Plant.rollout`).
"""
from __future__ import annotations

import math
import time

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..plant import Plant
from .mpc import MPC


class MovingHorizonEstimator:
    """The state of ``B`` plants from their readings and actions, one control step at a time.

    Examples:
        >>> import torch
        >>> from ks_torchrl.envs import KuramotoSivashinskyEnv
        >>> plant = KuramotoSivashinskyEnv(target="E2").plant
        >>> truth = plant.target.expand(2, -1) + 0.05 * torch.randn(2, 64, dtype=torch.float64)
        >>> mhe = MovingHorizonEstimator(plant, window=1.0, iters=5, candidates=truth + 0.01)
        >>> a = torch.zeros(2, 4, dtype=torch.float64)
        >>> v, est = truth, mhe.update(plant.observe(truth))
        >>> for _ in range(3):
        ...     v = plant.step(v, a)
        ...     est = mhe.update(plant.observe(v), a)
        >>> bool(plant.distance(est - v + plant.target).max() < 0.05), mhe.stats["steps"]
        (True, 4)
    """

    def __init__(self, plant: Plant, window: float = 5.0, iters: int = 10, lr: float = 0.02,
                 candidates: torch.Tensor | None = None, arrival_weight: float = 0.0, final_lr_ratio: float = 0.04):
        for name, value in (("window", window), ("lr", lr)):
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"MHE: {name}={value!r} must be positive and finite")
        if not (isinstance(iters, int) and iters >= 0):
            raise ValueError(f"MHE: iters={iters!r} must be a non-negative integer")
        if not 0 < final_lr_ratio <= 1:
            raise ValueError(f"MHE: final_lr_ratio={final_lr_ratio!r} must be in (0, 1]")
        self.decay = float(final_lr_ratio) ** (1.0 / max(1, int(iters) - 1))
        if not arrival_weight >= 0:
            raise ValueError(f"MHE: arrival_weight={arrival_weight!r} must be >= 0")
        self.plant, self.iters, self.lr, self.arrival_weight = plant, int(iters), float(lr), float(arrival_weight)
        self.window = max(1, int(math.ceil(window / plant.control_dt)))   # control steps
        if candidates is not None:
            candidates = torch.as_tensor(candidates, dtype=plant.dtype, device=plant.device).reshape(-1, plant.grid_size)
        self.candidates = candidates
        # the fit's variables: Fourier modes of the start over their typical size (the candidates'
        # RMS per mode): Adam's per-variable steps are then relative to each mode's size
        n = plant.grid_size
        if candidates is not None and candidates.shape[0] > 1:
            size = torch.fft.rfft(candidates - candidates.mean(0), dim=-1).abs().pow(2).mean(0).sqrt()
            self.mode_size = size.clamp_min(1e-3 * float(size.max()))
        else:
            self.mode_size = torch.ones(n // 2 + 1, dtype=plant.dtype, device=plant.device)
        self.reset()

    def reset(self) -> None:
        self.start = self.readings = self.actions = self.cand = self.cand_residual = None
        self.stats = {"steps": 0, "switches": 0, "iterations": 0, "skipped": 0, "seconds": 0.0}

    def _residuals(self, states: torch.Tensor) -> torch.Tensor:
        """Mean squared sensor residual per row of the window's states ``(B, K+1, N)``."""
        return (self.plant.observe(states) - self.readings).pow(2).sum(-1).mean(-1)

    def _window_states(self, start: torch.Tensor) -> torch.Tensor:
        if self.actions.shape[1] == 0:
            return start.unsqueeze(1)
        return self.plant.rollout(start, self.actions)

    def update(self, reading: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """The estimate of the current state ``(B, N)`` after ``reading`` ``(B, n_sensors)``, with
        ``action`` the amplitudes applied since the previous reading (``None`` at the first)."""
        t0 = time.perf_counter()
        p = self.plant
        reading = reading.to(p.dtype).reshape(-1, p.n_sensors)
        b = reading.shape[0]
        with torch.no_grad():
            if self.start is None or action is None or self.start.shape[0] != b:
                self.reset()
                self.readings = reading.unsqueeze(1)
                self.actions = torch.zeros(b, 0, p.n_actuators, dtype=p.dtype, device=p.device)
                self.start = p.target.expand(b, -1).clone()
                if self.candidates is not None:   # every row tracks every candidate while the window fills
                    c = self.candidates.shape[0]
                    self.cand = self.candidates.repeat(b, 1)                                   # (B C, N)
                    self.cand_residual = (p.observe(self.cand) - reading.repeat_interleave(c, 0)).pow(2).sum(-1)
            else:
                action = action.to(p.dtype).reshape(b, 1, p.n_actuators)
                self.readings = torch.cat([self.readings, reading.unsqueeze(1)], 1)
                self.actions = torch.cat([self.actions, action], 1)
                if self.actions.shape[1] > self.window:   # slide: the start advanced one step
                    self.start = p.step(self.start, self.actions[:, 0])
                    self.readings, self.actions = self.readings[:, 1:], self.actions[:, 1:]
                    self.cand = self.cand_residual = None   # the candidates' part is over once the window is full
                elif self.cand is not None:
                    c = self.candidates.shape[0]
                    self.cand = p.step(self.cand, action[:, 0].repeat_interleave(c, 0))
                    res = (p.observe(self.cand) - reading.repeat_interleave(c, 0)).pow(2).sum(-1)
                    self.cand_residual = self.cand_residual + torch.nan_to_num(res, nan=float("inf"))
            if self.cand is not None:   # a candidate that explains the readings so far better restarts the fit
                c = self.candidates.shape[0]
                k = self.actions.shape[1]
                best = self.cand_residual.reshape(b, c).div(k + 1).min(1)
                fit = torch.nan_to_num(self._residuals(self._window_states(self.start)), nan=float("inf"))
                better = best.values < fit
                if bool(better.any()):
                    self.start[better] = self.candidates[best.indices[better]]
                    self.stats["switches"] += int(better.sum())
        self._fit()
        with torch.no_grad():
            estimate = self._window_states(self.start)[:, -1]
        self.stats["steps"] += 1
        self.stats["seconds"] += time.perf_counter() - t0
        return estimate

    def _fit(self) -> None:
        if self.iters == 0:
            return
        prior = self.start.detach().clone()
        n = self.plant.grid_size
        theta = torch.view_as_real(torch.fft.rfft(prior, dim=-1) / self.mode_size).clone().requires_grad_(True)
        opt = torch.optim.Adam([theta], lr=self.lr)
        schedule = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=self.decay)
        with torch.enable_grad():
            for _ in range(self.iters):
                x = torch.fft.irfft(torch.view_as_complex(theta) * self.mode_size, n=n, dim=-1)
                res = self._residuals(self._window_states(x))
                if self.arrival_weight > 0:
                    res = res + self.arrival_weight * (x - prior).pow(2).mean(-1)
                opt.zero_grad()
                res.sum().backward()   # rows independent: each row's gradient is its own residual's
                grad = theta.grad
                bad = ~torch.isfinite(grad).flatten(1).all(-1)
                if bool(bad.all()):
                    self.stats["skipped"] += 1
                    break
                grad[bad] = 0.0
                opt.step()
                schedule.step()
                self.stats["iterations"] += 1
        with torch.no_grad():
            x = torch.fft.irfft(torch.view_as_complex(theta.detach()) * self.mode_size, n=n, dim=-1)
            ok = torch.isfinite(x).all(-1)
            self.start = torch.where(ok.unsqueeze(-1), x, prior)


class OutputFeedbackMPC(TensorDictModuleBase):
    """The full-state :class:`~ks_torchrl.agents.mpc.MPC` on the :class:`MovingHorizonEstimator`'s
    estimate: a TorchRL policy module that reads only the sensors (the newest reading of the env's
    ``"observation"``, its frame history's last ``n_sensors`` entries) and writes ``"action"`` and
    ``"estimate"`` (the estimated current state, float32). A batch of another size, or
    ``reset()``, starts both afresh. With ``replan=True`` (the default) the MPC's plan is
    optimised again at length (its ``first_iters``, from the shifted plan) at the step where the
    estimator's window is first full: the first plan was made on the estimate of one reading, and
    a few iterations a step do not leave that plan's basin.

    Examples:
        >>> from ks_torchrl.envs import KuramotoSivashinskyEnv, PerturbedState, get_system
        >>> near = PerturbedState(get_system("ks").target_state("E2"), amplitude=0.2, max_mode=8)
        >>> env = KuramotoSivashinskyEnv(target="E2", batch_size=[2], initial=near, actuator_normalisation="variance")
        >>> mhe = MovingHorizonEstimator(env.plant, window=1.0, iters=2)
        >>> ctrl = OutputFeedbackMPC(mhe, MPC(env.plant, horizon=1.0, iters=2, first_iters=5))
        >>> td = env.rollout(3, ctrl)
        >>> td["action"].shape, td["estimate"].shape
        (torch.Size([2, 3, 4]), torch.Size([2, 3, 64]))
    """

    def __init__(self, estimator: MovingHorizonEstimator, mpc: MPC, observation_key: str = "observation",
                 replan: bool = True):
        super().__init__()
        self.estimator, self.mpc, self.replan = estimator, mpc, bool(replan)
        self.in_keys, self.out_keys = [observation_key], ["action", "estimate"]
        self.last_action = None

    def reset(self) -> None:
        self.estimator.reset()
        self.mpc.reset()
        self.last_action = None

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        n = self.estimator.plant.n_sensors
        reading = td.get(self.in_keys[0])[..., -n:].reshape(-1, n)
        if self.last_action is not None and self.last_action.shape[0] != reading.shape[0]:
            self.reset()
        estimate = self.estimator.update(reading, self.last_action)
        if self.replan and self.estimator.stats["steps"] == self.estimator.window + 1 and self.mpc.plan is not None:
            iters = self.mpc.iters
            self.mpc.iters = self.mpc.first_iters   # this step's plan at length, on the first full window's estimate
            try:
                action = self.mpc.act(estimate)
            finally:
                self.mpc.iters = iters
        else:
            action = self.mpc.act(estimate)
        self.last_action = action.detach().float().to(action.dtype)   # what the env applies: float32
        td.set("action", action.to(torch.float32).reshape(*td.batch_size, -1))
        td.set("estimate", estimate.to(torch.float32).reshape(*td.batch_size, -1))
        return td


__all__ = ["MovingHorizonEstimator", "OutputFeedbackMPC"]
