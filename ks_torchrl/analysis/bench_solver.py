"""Throughput of the simulator: the bare solver against a NumPy loop, gradients through the
plant's closed loop, and the TorchRL env over the solver (``ks-torchrl bench solver``,
``gradient``, ``env``; the env half of ``scaling``).

Each figure is the best of a few repeats of a timed loop after a warm-up
(:func:`~ks_torchrl.analysis.timing.best_rate`). The tables are :mod:`~ks_torchrl.analysis.bench`'s.
"""
from __future__ import annotations

import numpy as np
import torch

from ..agents.networks import make_actor_net
from ..envs import KuramotoSivashinskyEnv
from ..pipeline.config import load_config
from ..plant import Plant, closed_loop
from ..solver import GaussianActuators, PointSensors, ks_solver
from . import peers
from .timing import best_rate as _best_rate


def numpy_sirk3_steps_per_s(n_steps: int = 200, L: float = 22.0, N: int = 64, dt: float = 0.05) -> float:
    """A straightforward single-trajectory NumPy implementation of the same RK3 scheme (baseline)."""
    q = 2 * np.pi / L * np.arange(N // 2 + 1)
    lam = q**2 - q**4
    p = -0.5j * q
    p[-1] = 0.0
    rng = np.random.default_rng(0)
    v = rng.standard_normal(N) * 0.1
    v -= v.mean()

    def nonlinear(v_hat):
        return p * np.fft.rfft(np.fft.irfft(v_hat, n=N) ** 2)

    def run():
        v_hat = np.fft.rfft(v)
        for _ in range(n_steps):
            u1 = (v_hat * (1 + dt / 6 * lam) + dt / 3 * nonlinear(v_hat)) / (1 - dt / 6 * lam)
            u2 = (v_hat * (1 + dt / 4 * lam) + dt / 2 * nonlinear(u1)) / (1 - dt / 4 * lam)
            v_hat = (v_hat * (1 + dt / 2 * lam) + dt * nonlinear(u2)) / (1 - dt / 2 * lam)
        return v_hat

    return _best_rate(run, n_steps)


#: Solver configurations of ``bench solver``: (backend, compile).
SOLVER_CONFIGS = (("fft", False), ("dense", False), ("dense", True))


def solver_throughput(batches=(1, 16, 256, 4096), dtypes=("float64", "float32"),
                      devices=None, scheme: str = "sirk3", configs=SOLVER_CONFIGS, n_steps: int = 20,
                      with_peers: bool = True) -> list[dict]:
    """Env-solver-steps per second (batch size x steps / s) of :class:`SpectralSolver` for each
    backend (FFT, dense matrices; eager or compiled), against a NumPy single-trajectory loop.

    Each call advances ``n_steps`` steps with a held forcing, as the env does over its control
    intervals (the compiled path runs them as one block: ``compile_steps`` is 20).
    """
    devices = devices or (["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"])
    baseline = numpy_sirk3_steps_per_s()
    rows = []
    for device in devices:
        for dtype_name in dtypes:
            dtype = getattr(torch, dtype_name)
            for backend, compiled in configs:
                solver = ks_solver(scheme=scheme, dtype=dtype, device=device, backend=backend, compile=compiled)
                for batch in batches:
                    v = 0.1 * torch.randn(batch, 64, dtype=dtype, device=device)
                    g = 0.1 * torch.randn(batch, 64, dtype=dtype, device=device)

                    def run():
                        solver.advance(v, n_steps, g)
                        if device == "cuda":
                            torch.cuda.synchronize()

                    rate = _best_rate(run, batch * n_steps)
                    rows.append({"batch": batch, "dtype": dtype_name, "device": device, "scheme": scheme,
                                 "backend": backend, "compile": compiled, "steps_per_s": rate,
                                 "baseline_steps_per_s": baseline, "speedup_vs_numpy": rate / baseline})
    if with_peers and "float64" in dtypes and "cpu" in devices:
        for r in peer_solver_rows(batches):
            rows.append({**r, "baseline_steps_per_s": baseline, "speedup_vs_numpy": r["steps_per_s"] / baseline})
    return rows


def peer_solver_rows(batches=(1, 16, 256, 4096)) -> list[dict]:
    """exponax's solver rows beside the project's, where it is importable (``pip install .[peers]``)."""
    if not peers.available():
        return []
    return [{"batch": r["batch"], "dtype": "float64", "device": "cpu", "scheme": "etdrk2", "backend": peers.PEER,
             "compile": True, "steps_per_s": r["steps_per_s"]} for r in peers.solver_rows(batches)]


#: ``bench grids``: (L, N) of the long domains at 1.28 grid points per unit length (L200's grid and
#: its doublings).
GRIDS = ((200.0, 256), (400.0, 512), (800.0, 1024))


def grid_rows(grids=GRIDS, batches=(1, 16), n_steps: int = 20, with_peers: bool = True) -> list[dict]:
    """Solver-steps per second (batch x steps / s) on the long grids: the project's FFT solver
    (float64, eager, its RK3 scheme) beside exponax's ETDRK2 stepper of the same L, N and step
    (``pip install .[peers]``; ``ratio`` is the project's rate over the peer's, measured in the same run)."""
    rows = []
    for L, N in grids:
        solver = ks_solver(L=L, N=N)
        for batch in batches:
            v = 0.1 * torch.randn(batch, N, dtype=torch.float64)
            g = 0.1 * torch.randn(batch, N, dtype=torch.float64)
            rate = _best_rate(lambda: solver.advance(v, n_steps, g), batch * n_steps)
            rows.append({"L": L, "N": N, "batch": batch, "steps_per_s": rate, "peer_steps_per_s": None, "ratio": None})
        if with_peers and peers.available():
            for row, peer in zip(rows[-len(batches):], peers.solver_rows(batches, n_steps, L=L, N=N)):
                row.update(peer_steps_per_s=peer["steps_per_s"], ratio=row["steps_per_s"] / peer["steps_per_s"])
    return rows


#: The configurations of ``bench gradient``: the solver's options, by name.
GRADIENT_CONFIGS = {
    "fft+autograd": {"backend": "fft", "gradient": "autograd"},
    "fft+adjoint": {"backend": "fft", "gradient": "adjoint"},
    "dense+adjoint, compiled": {"backend": "dense", "compile": True, "gradient": "adjoint", "compile_gradient": True},
}


def gradient_throughput(batches=(1, 16, 64, 128, 256), modes=("actions", "policy"), configs=None,
                        control_steps: int = 80, recipe: str = "E1", dtype: str = "float64",
                        with_peers: bool = True) -> list[dict]:
    """Forward and forward+backward solver-steps/s (``B x K x control_interval / s``) through
    :func:`~ks_torchrl.plant.closed_loop`: ``K = control_steps`` control steps of the KS plant
    (L = 22, N = 64, dt = 0.05, 5 solver steps each, 4 actuators), loss the mean log RMS
    distance to a target over the control steps, differentiated with respect to the actions
    ``(B, K, 4)`` (``mode="actions"``) or to the weights of ``recipe``'s actor in the loop
    (``mode="policy"``). Beside them, where exponax is importable, the same actions workload
    under ``jax.grad`` (:func:`~ks_torchrl.analysis.peers.gradient_rows`), in the same run.
    """
    cfg = load_config(recipe)
    configs = configs or GRADIENT_CONFIGS
    torch_dtype = getattr(torch, dtype)
    with_peers = with_peers and peers.available() and "actions" in modes and dtype == "float64"
    frames = cfg.env.frame_stack
    loops = {}
    for name, options in configs.items():
        solver = ks_solver(dtype=torch_dtype, **options)
        plant = Plant(solver, GaussianActuators(solver.grid), PointSensors(solver.grid),
                      target=torch.zeros(64, dtype=torch_dtype))
        actor = make_actor_net(plant.n_sensors * frames, plant.n_actuators, tuple(cfg.network.actor_hidden),
                               tuple(cfg.network.actor_activations), plant.action_bound)
        loops[name] = (plant, actor)
    rows = []
    # batch by batch, the peer right after the project's configurations: the machine's drift
    # between the figures that are compared stays small
    for batch in batches:
        peer = None
        for name, (plant, actor) in loops.items():
            for mode in modes:
                gen = torch.Generator().manual_seed(batch)
                v0 = 0.5 * torch.randn(batch, 64, dtype=torch_dtype, generator=gen)
                v0 = v0 - v0.mean(-1, keepdim=True)
                actions = (0.3 * torch.randn(batch, control_steps, 4, dtype=torch_dtype, generator=gen)).requires_grad_()
                loop = ({"actions": actions} if mode == "actions" else {"policy": actor, "frames": frames})

                def fwd(plant=plant, v0=v0, loop=loop):
                    closed_loop(plant, v0, control_steps, **loop)

                def fwd_bwd(plant=plant, v0=v0, loop=loop):
                    d = closed_loop(plant, v0, control_steps, grad=True, **loop).distances[:, 1:]
                    d.log().mean().backward()

                units = batch * control_steps * plant.control_interval
                rows.append({"batch": batch, "backend": name, "dtype": dtype, "mode": mode,
                             "fwd_steps_per_s": _best_rate(fwd, units, min_time=0.3),
                             "fwd_bwd_steps_per_s": _best_rate(fwd_bwd, units, min_time=0.3)})
        if with_peers:
            (r,) = peers.gradient_rows((batch,), control_steps)
            peer = {"batch": batch, "backend": peers.PEER, "dtype": dtype, "mode": "actions",
                    "fwd_steps_per_s": r["fwd_steps_per_s"], "fwd_bwd_steps_per_s": r["fwd_bwd_steps_per_s"]}
            rows.append(peer)
        for r in rows:
            if r["batch"] == batch:
                r["fwd_bwd_vs_peer"] = (r["fwd_bwd_steps_per_s"] / peer["fwd_bwd_steps_per_s"]
                                        if peer is not None and r["mode"] == "actions" else None)
    return rows


def env_throughput(batches=(1, 16, 256), n_steps: int = 50, include_state=(False, True)) -> list[dict]:
    """``env.rollout`` frames/s (plants x control steps / s) against the raw solver doing the same work.

    The raw figure runs ``solver.advance`` for ``control_interval`` steps per action with the
    same actuator forcing, so ``overhead = env_time / solver_time`` is the cost of EnvBase and
    the TensorDicts. ``include_state=False`` is the env as the policy uses it (sensor observations
    only); ``True`` also emits the full state and its Fourier amplitudes every step.
    """

    rows = []
    for batch, with_state in [(b, w) for w in include_state for b in batches]:
        env = KuramotoSivashinskyEnv(batch_size=(batch,), horizon=10**9, include_state=with_state)
        env.set_seed(0)
        env.reset()
        actions = 0.5 * (2 * torch.rand(n_steps, batch, 4) - 1)

        def env_run():
            env.rollout(n_steps, break_when_any_done=False, auto_reset=False,
                        tensordict=env.reset())

        state = env.state

        def solver_run():
            v = state
            for t in range(n_steps):
                v = env.plant.step(v, actions[t])

        env_fps = _best_rate(env_run, batch * n_steps, min_time=0.6)
        solver_fps = _best_rate(solver_run, batch * n_steps, min_time=0.6)
        rows.append({"batch": batch, "include_state": with_state, "control_interval": env.control_interval,
                     "env_frames_per_s": env_fps, "solver_frames_per_s": solver_fps,
                     "env_over_solver_time": solver_fps / env_fps})
    return rows


def _default_batches(device: str) -> tuple:
    top = 65536 if device.startswith("cuda") else 4096
    return tuple(b for b in (1, 4, 16, 64, 256, 1024, 4096, 16384, 65536) if b <= top)


def env_scaling(batches=None, device: str | None = None, n_steps: int = 20) -> list[dict]:
    """Env frames/s (plants x control steps / s, sensor observations only) against batch size."""

    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    rows = []
    for batch in batches or _default_batches(device):
        env = KuramotoSivashinskyEnv(batch_size=(batch,), horizon=10**9, include_state=False, device=device)
        env.set_seed(0)

        def run():
            env.rollout(n_steps, break_when_any_done=False, auto_reset=False, tensordict=env.reset())
            if device.startswith("cuda"):
                torch.cuda.synchronize()

        rows.append({"device": device, "batch": batch, "env_frames_per_s": _best_rate(run, batch * n_steps, 0.5, 2)})
    return rows


__all__ = ["GRADIENT_CONFIGS", "SOLVER_CONFIGS", "env_scaling", "env_throughput", "gradient_throughput",
           "numpy_sirk3_steps_per_s", "peer_solver_rows", "solver_throughput"]
