r"""Model-based baselines of the paper's appendix A: LQR (full state) and LQG (4 sensors).

**Linear model.** About an equilibrium :math:`v_E`, the deviation :math:`e = v - v_E` obeys
:math:`\dot e = J e + \Pi\Phi^\top a` and the sensors read :math:`y - y_E = S^\top e`, with
:math:`J` the Jacobian of the KS right-hand side (:meth:`SpectralSolver.jacobian`),
:math:`\Phi` the actuator shapes, :math:`\Pi` the removal of the spatial mean (the solver removes
the mean of the forcing) and :math:`S` the sensor evaluation matrix.

**Reduced state.** The mean mode is conserved and no zero-mean forcing reaches it: its
eigenvalue 0 is uncontrollable, so the pair is not stabilisable in :math:`\mathbb R^N` and no
Riccati solver accepts it. The state is therefore written in an orthonormal basis
:math:`Q \in \mathbb R^{N\times(N-1)}` of the zero-mean subspace, :math:`e = \sqrt N\,Q z`,
so that :math:`\|z\|_2` is the RMS distance :math:`d` of the env. The translation mode
:math:`\partial_x v_E` (the other eigenvalue 0 at an equilibrium) is kept: the actuators and
sensors break the translation symmetry, so it is controllable and observable, and the Riccati
solvers accept it (checked by the tests through the closed-loop eigenvalues).

**In a box** (Kolmogorov flow, a state of :math:`N_yN_x` points) a dense model of every point is
too large for the Riccati solvers (4096 states at 64 x 64), and the model is a Galerkin truncation
instead: :math:`z` holds the real and imaginary parts (the cosine and sine fields, scaled so that
:math:`\|z\|_2` is the RMS of the deviation over the kept modes) of the Fourier modes with
:math:`|k_x|, |k_y| \le K` (:data:`BOX_MODES`, physical wavenumbers; the mean and the Nyquist modes
excluded), :math:`A = Q^\top J Q` from the Jacobian-vector products of the right-hand side on the
:math:`m` basis fields alone (not the dense Jacobian), :math:`B = Q^\top\Phi^\top/\sqrt N`,
:math:`C = \sqrt N\,S^\top Q`. The laminar flow :math:`\omega_L \propto \cos(ny)` couples
:math:`(k_x, k_y)` to :math:`(k_x, k_y \pm n)` only; its 38 unstable eigenvalues at Re 40, n 4 (up to
2.35) are all in the square truncation from :math:`K = 6` (a disc :math:`|k| \le 6` has 26), and
the leading ones are within 1 % of the full grid's at :math:`K = 8`. The modes left out are damped by
viscosity (:math:`\nu K^2 = 1.6`) and are not fed back: only LQR (full state) is built on a box.

**Gains.** The continuous LQR gain minimises :math:`\int d^2 + r\,|a|^2\,dt`
(``scipy.linalg.solve_continuous_are``). The env holds each action for
:math:`T = ` ``control_interval`` :math:`\times\,\Delta t`, so the deployed controllers use the
zero-order-hold discretisation :math:`A_d = e^{AT}`, :math:`B_d = \int_0^T e^{As}ds\,B`
(one matrix exponential of the augmented matrix) and the discrete Riccati equations
(``solve_discrete_are``) with the same weights times :math:`T`. The LQG estimator is the steady
Kalman filter of :math:`z_{k+1} = A_d z_k + B_d a_k + w_k`, :math:`y_k = C z_k + \nu_k` with
process noise covariance :math:`W = w\,I` (``process_noise``, per control interval) and sensor
noise covariance :math:`V = \sigma^2 I` (``sensor_noise``). Actions saturate at the env's bound;
the estimator predicts with the saturated action it applied.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Unbounded
from torchrl.envs import TensorDictPrimer


#: The Galerkin truncation of a box: the Fourier modes with :math:`|k_x|, |k_y| \le` 8 (twice the
#: forcing wavenumber of the K40 plants; 288 coordinates on the :math:`2\pi` box).
BOX_MODES = 8.0


@dataclass
class LinearModel:
    """Continuous linearisation about ``target`` in reduced coordinates ``z`` (see module doc)."""
    A: np.ndarray          # (m, m)
    B: np.ndarray          # (m, n_actuators)
    C: np.ndarray          # (n_sensors, m)
    basis: np.ndarray      # (N, m): v = target + sqrt(N) basis z
    target: np.ndarray     # (N,): flattened in a box
    sensor_target: np.ndarray  # (n_sensors,)
    period: float          # control interval T in time units
    action_bound: float
    state_shape: tuple | None = None   # the env's state (N_y, N_x) in a box; None on a line

    @classmethod
    def from_env(cls, env, modes: float = BOX_MODES) -> "LinearModel":
        """The linearisation about the target of a :class:`SpectralPDEEnv` (or a transformed one);
        in a box, the truncation to the Fourier modes ``|k_x|, |k_y| <= modes`` (module doc)."""
        base = getattr(env, "base_env", env)
        solver, grid = base.solver, base.solver.grid
        target = base.target.to(torch.float64).cpu()
        n = grid.n_points
        if grid.ndim == 2:   # J on the m basis fields alone, by jvps: (n, m) = J Q
            basis = _fourier_basis(grid, modes)                               # (n, m), orthonormal
            fields = torch.from_numpy(basis.T * np.sqrt(n)).reshape(-1, *grid.shape).to(solver.device)
            jq = torch.cat([torch.func.jvp(solver.rhs, (target.to(solver.device).expand_as(f).clone(),), (f,))[1]
                            for f in fields.split(128)]).reshape(-1, n).cpu().numpy()
            A = basis.T @ jq.T / np.sqrt(n)
        else:
            basis = sla.null_space(np.ones((1, n)))                           # orthonormal, zero mean
            A = basis.T @ solver.jacobian(target).cpu().numpy() @ basis
        target = target.reshape(-1).numpy()
        shapes = base.actuators.shapes.to(torch.float64).cpu().reshape(-1, n).numpy()
        shapes = shapes - shapes.mean(-1, keepdims=True)
        matrix = base.sensors.matrix                                          # y = v @ sensors; None: a nonlinear probe
        sensors = np.zeros((n, 0)) if matrix is None else matrix.to(torch.float64).cpu().numpy()
        scale = np.sqrt(n)
        return cls(A=A, B=basis.T @ shapes.T / scale, C=scale * sensors.T @ basis, basis=basis, target=target,
                   sensor_target=target @ sensors, period=base.control_interval * solver.dt,
                   action_bound=base.action_bound, state_shape=tuple(grid.shape) if grid.ndim == 2 else None)

    def reduce(self, v: np.ndarray) -> np.ndarray:
        """The reduced deviation ``z`` of states ``(*batch, *state)`` (flattened in a box)."""
        if self.state_shape is not None:
            v = np.asarray(v).reshape(*np.shape(v)[:np.ndim(v) - len(self.state_shape)], -1)
        return (v - self.target) @ self.basis / np.sqrt(self.target.shape[-1])

    def discretise(self) -> tuple[np.ndarray, np.ndarray]:
        """Zero-order hold over one control interval: ``(A_d, B_d)``."""
        m, k = self.B.shape
        aug = np.zeros((m + k, m + k))
        aug[:m, :m], aug[:m, m:] = self.A, self.B
        expo = sla.expm(aug * self.period)
        return expo[:m, :m], expo[:m, m:]

    def lqr_continuous(self, action_weight: float = 1.0) -> np.ndarray:
        """Gain ``K`` of :math:`a = -Kz` minimising :math:`\\int |z|^2 + r|a|^2`."""
        m, k = self.B.shape
        P = sla.solve_continuous_are(self.A, self.B, np.eye(m), action_weight * np.eye(k))
        return self.B.T @ P / action_weight

    def lqr(self, action_weight: float = 1.0) -> np.ndarray:
        """Discrete gain for the held actions (same weights, integrated over the interval)."""
        Ad, Bd = self.discretise()
        m, k = self.B.shape
        Q, R = self.period * np.eye(m), self.period * action_weight * np.eye(k)
        try:
            P = sla.solve_discrete_are(Ad, Bd, Q, R)
        except (np.linalg.LinAlgError, ValueError) as err:
            raise ValueError(f"no LQR gain at action weight {action_weight:g}: {self._unreachable() or err}") from None
        gain = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        # in a box, an unreachable unstable mode can give a finite P whose gain does not stabilise
        if self.state_shape is not None and np.abs(np.linalg.eigvals(Ad - Bd @ gain)).max() >= 1.0:
            raise ValueError(f"no stabilising LQR gain at action weight {action_weight:g}: "
                             f"{self._unreachable() or 'the closed loop of the linear model is unstable'}")
        return gain

    def _unreachable(self) -> str | None:
        """The fastest unstable eigenvalue of ``A`` the actuators cannot reach (the PBH rank test), in words."""
        m = self.A.shape[0]
        for lam in sorted(np.linalg.eigvals(self.A), key=lambda x: -x.real):
            if lam.real <= 0:
                return None
            sv = np.linalg.svd(np.hstack([self.A - lam * np.eye(m), self.B]), compute_uv=False)
            if sv[-1] < 1e-9 * sv[0]:
                return (f"the actuators cannot reach the unstable mode of growth rate {lam.real:.3g} "
                        "(not stabilisable: add or move actuators)")
        return None

    def kalman(self, process_noise: float = 1e-4, sensor_noise: float = 0.05) -> np.ndarray:
        """Steady Kalman gain ``L`` of the measurement update :math:`z \\leftarrow z + L(y - Cz)`."""
        Ad, _ = self.discretise()
        m, p = self.A.shape[0], self.C.shape[0]
        W, V = process_noise * np.eye(m), sensor_noise**2 * np.eye(p)
        P = sla.solve_discrete_are(Ad.T, self.C.T, W, V)                      # prior covariance
        return P @ self.C.T @ np.linalg.inv(self.C @ P @ self.C.T + V)


def _fourier_basis(grid, modes: float) -> np.ndarray:
    """Orthonormal ``(N, m)``: per mode of the half plane (k_x > 0, or k_x = 0 < k_y) with
    ``|k_x|, |k_y| <= modes``, Nyquist rows and columns excluded, sqrt(2/N) cos(k.x) and sqrt(2/N) sin(k.x)."""
    kx, ky = (k.expand(grid.spectral_shape).cpu() for k in grid.wavenumbers)
    (nx, ny), tol = grid.sizes, 1e-9 * max(1.0, modes)
    keep = (kx.abs() <= modes + tol) & (ky.abs() <= modes + tol) & ((kx > 0) | ((kx == 0) & (ky > 0)))
    keep[ny // 2, :], keep[:, nx // 2] = False, False
    phase = torch.einsum("md,yxd->myx", torch.stack([kx[keep], ky[keep]], -1), grid.points.cpu())
    fields = torch.stack([phase.cos(), phase.sin()], 1).reshape(-1, grid.n_points)
    return (fields.T * np.sqrt(2.0 / grid.n_points)).numpy()


def _t(a) -> torch.Tensor:
    return torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float64)


class LQRPolicy(TensorDictModuleBase):
    r"""Full-state feedback :math:`a = \mathrm{clip}(-K z)`, :math:`z` the reduced deviation of ``"state"``.

    A reference with full information: it reads the true state, so sensor noise and delay
    transforms (which act on ``"observation"``) do not reach it.

    Examples:
        >>> from ks_torchrl.envs import KuramotoSivashinskyEnv
        >>> env = KuramotoSivashinskyEnv(target="E2", initial="E2", batch_size=[2])
        >>> policy = LQRPolicy(LinearModel.from_env(env))
        >>> env.rollout(4, policy)["action"].shape
        torch.Size([2, 4, 4])
    """

    def __init__(self, model: LinearModel, action_weight: float = 1.0, state_key="state"):
        super().__init__()
        self.in_keys, self.out_keys = [state_key], ["action"]
        self.model, self.action_weight = model, action_weight
        gain = model.lqr(action_weight)
        # a = -K Q^T (v - v_E) / sqrt(N): one (N, n_act) matrix on the full state
        self.register_buffer("gain", _t(model.basis @ gain.T / np.sqrt(model.target.shape[-1])))
        self.register_buffer("target", _t(model.target))
        self.bound = model.action_bound
        self.state_dims = 1 if model.state_shape is None else len(model.state_shape)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        v = td.get(self.in_keys[0]).to(torch.float64)
        if v.shape[-1] != self.target.shape[-1]:   # a box's (N_y, N_x), not yet flattened (make_env flattens it)
            v = v.flatten(-self.state_dims)
        action = -(v - self.target) @ self.gain
        td.set("action", action.clamp(-self.bound, self.bound).to(torch.float32))
        return td


class LQGPolicy(TensorDictModuleBase):
    r"""LQR gain on the steady Kalman estimate from the sensors; the estimate lives in the TensorDict.

    Per control step, with the prior :math:`\hat z^-` read from ``"lqg_estimate"``:
    :math:`\hat z = \hat z^- + L(y - y_E - C\hat z^-)`, :math:`a = \mathrm{clip}(-K\hat z)`, and the
    next prior :math:`A_d\hat z + B_d a` is written to ``("next", "lqg_estimate")``. The estimate
    starts at 0 (the target) on every (partial) reset: append :meth:`make_tensordict_primer` to
    the env, as for TorchRL's recurrent modules. Only the newest ``n_sensors`` entries of
    ``"observation"`` are used, so the policy runs behind a ``CatFrames`` history as well.

    Examples:
        >>> from ks_torchrl.envs import KuramotoSivashinskyEnv
        >>> env = KuramotoSivashinskyEnv(target="E2", initial="E2", batch_size=[2])
        >>> policy = LQGPolicy(LinearModel.from_env(env))
        >>> env = env.append_transform(policy.make_tensordict_primer())
        >>> env.rollout(4, policy)["next", "lqg_estimate"].shape
        torch.Size([2, 4, 63])
    """

    estimate_key = "lqg_estimate"

    def __init__(self, model: LinearModel, action_weight: float = 1.0, process_noise: float = 1e-4,
                 sensor_noise: float = 0.05, observation_key="observation"):
        if model.state_shape is not None:
            raise ValueError("law 'lqg' is not built on a box: its model is a Galerkin truncation for full-state "
                             "LQR (law 'lqr')")
        super().__init__()
        self.in_keys = [observation_key, self.estimate_key]
        self.out_keys = ["action", ("next", self.estimate_key)]
        self.model = model
        Ad, Bd = model.discretise()
        for name, value in dict(gain=model.lqr(action_weight), kalman=model.kalman(process_noise, sensor_noise),
                                Ad=Ad, Bd=Bd, C=model.C, sensor_target=model.sensor_target).items():
            self.register_buffer(name, _t(value))
        self.bound = model.action_bound

    def make_tensordict_primer(self) -> TensorDictPrimer:
        m = self.Ad.shape[0]
        return TensorDictPrimer({self.estimate_key: Unbounded((m,), dtype=torch.float64)}, expand_specs=True)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        n_sensors = self.C.shape[0]
        y = td.get(self.in_keys[0])[..., -n_sensors:].to(torch.float64) - self.sensor_target
        prior = td.get(self.estimate_key).to(torch.float64)
        estimate = prior + (y - prior @ self.C.T) @ self.kalman.T
        action = (-estimate @ self.gain.T).clamp(-self.bound, self.bound)
        td.set("action", action.to(torch.float32))
        td.set(("next", self.estimate_key), estimate @ self.Ad.T + action @ self.Bd.T)
        return td


class ProportionalPolicy(TensorDictModuleBase):
    r"""Local proportional feedback :math:`a_i = \mathrm{clip}(-k\,(y_i - y_i^*))`: each actuator
    against its own sensor's deviation from the target's reading (the reference of the local tasks:
    no model, no state; sensor ``i`` is actuator ``i``'s, so the counts must agree). Only the newest
    ``n_sensors`` entries of ``"observation"`` are read, so it runs behind a ``CatFrames`` history.

    Examples:
        >>> from ks_torchrl.envs import KuramotoSivashinskyEnv
        >>> env = KuramotoSivashinskyEnv(target="E0", batch_size=[2])
        >>> policy = ProportionalPolicy(torch.zeros(4), gain=2.0, action_bound=0.5)
        >>> env.rollout(4, policy)["action"].abs().max() <= 0.5
        tensor(True)
    """

    def __init__(self, sensor_target, gain: float, action_bound: float, n_actuators: int | None = None,
                 observation_key="observation"):
        super().__init__()
        sensor_target = torch.as_tensor(sensor_target, dtype=torch.float32)
        if n_actuators is not None and n_actuators != sensor_target.shape[-1]:
            raise ValueError(f"a proportional controller pairs each actuator with one sensor: "
                             f"{n_actuators} actuators, {sensor_target.shape[-1]} sensors")
        if not gain >= 0:
            raise ValueError(f"the proportional gain must be a number >= 0, got {gain}")
        self.in_keys, self.out_keys = [observation_key], ["action"]
        self.register_buffer("sensor_target", sensor_target)
        self.gain, self.bound = float(gain), float(action_bound)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        y = td.get(self.in_keys[0])[..., -self.sensor_target.shape[-1]:]
        td.set("action", (-self.gain * (y - self.sensor_target)).clamp(-self.bound, self.bound))
        return td


__all__ = ["BOX_MODES", "LQGPolicy", "LQRPolicy", "LinearModel", "ProportionalPolicy"]
