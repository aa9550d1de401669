"""Throughput of the solver in two dimensions (``ks-torchrl bench 2d``): Kolmogorov flow beside
exponax's ``KolmogorovFlowVorticity`` stepping the same discrete equation.

Each figure is the best of a few repeats of a timed loop after a warm-up
(:func:`~ks_torchrl.analysis.timing.best_rate`); the project's row and the peer's of one grid,
batch and dtype are measured one after the other, so that the machine's drift between the two
figures compared stays small. The table is :mod:`~ks_torchrl.analysis.bench`'s.
"""
from __future__ import annotations

import math
import resource
import time

import torch

from ..agents.networks import AgentsPolicy, LocalActorNet
from ..envs.kolmogorov import KolmogorovEnv, laminar_state
from ..plant import PerturbedState, closed_loop
from ..solver import KolmogorovFlow, SpectralSolver
from ..transforms import ActuatorAgents
from . import peers
from .timing import best_rate

#: ``bench 2d``: the grids (N x N points on [0, 2 pi)^2), the batches and the dtypes.
KOLMOGOROV_SIZES = (32, 64, 128)
KOLMOGOROV_BATCHES = (1, 16, 64)
KOLMOGOROV_DTYPES = ("float64", "float32")


def kolmogorov_rows(sizes=KOLMOGOROV_SIZES, batches=KOLMOGOROV_BATCHES, dtypes=KOLMOGOROV_DTYPES,
                    n_steps: int = 20, Re: float = 40.0, n: int = 4, dt: float = 0.01, with_peers: bool = True,
                    min_time: float = 0.4) -> list[dict]:
    """Solver-steps per second (batch x steps / s) of Kolmogorov flow (Re = 40, forcing wavenumber
    4, no drag, the 2/3 rule) on ``N x N`` points of ``[0, 2 pi)^2``: the project's FFT solver
    (ETDRK2, ``dt = 0.01``, eager, ``n_steps`` steps a call) from a perturbed laminar state, and
    beside it, where exponax is importable (``pip install .[peers]``), its
    ``KolmogorovFlowVorticity`` stepper of the same equation and step under ``jax.jit``, ``vmap``
    over the batch and ``lax.scan`` over the steps. ``ratio`` is the project's rate over the
    peer's; ``peer`` is ``None`` (and the peer's columns too) where exponax is missing.
    """
    with_peers = with_peers and peers.available()
    rows = []
    for N in sizes:
        for dtype_name in dtypes:
            dtype = getattr(torch, dtype_name)
            pde = KolmogorovFlow(Re=Re, n=n)
            solver = SpectralSolver(pde, L=(2 * math.pi, 2 * math.pi), N=(N, N), dt=dt, scheme="etdrk2", dtype=dtype)
            for batch in batches:
                gen = torch.Generator().manual_seed(batch)
                w = pde.laminar(solver.grid) + torch.randn(batch, N, N, dtype=torch.float64, generator=gen).to(dtype)
                rate = best_rate(lambda: solver.advance(w, n_steps), batch * n_steps, min_time=min_time)
                row = {"N": N, "batch": batch, "dtype": dtype_name, "scheme": "etdrk2", "dt": dt,
                       "threads": torch.get_num_threads(), "steps_per_s": rate,
                       "peer": None, "peer_steps_per_s": None, "ratio": None}
                if with_peers:
                    (peer,) = peers.kolmogorov_rows((N,), (batch,), dtype_name, n_steps, Re=Re, n=n, dt=dt,
                                                    min_time=min_time)
                    row.update(peer=peers.PEER, peer_steps_per_s=peer["steps_per_s"],
                               ratio=rate / peer["steps_per_s"])
                rows.append(row)
    return rows


def _plant_env(N: int, batch: int, lattice: int):
    start = PerturbedState(laminar_state(grid=(N, N)).reshape(-1), amplitude=3.0)
    return KolmogorovEnv(grid=(N, N), actuator_lattice=(lattice, lattice), sensor_lattice=(lattice, lattice),
                         initial=start, batch_size=[batch], include_state=False, local_distance=True)


def kolmogorov_env_rows(N: int = 64, batches=(1, 16), lattice: int = 8, steps: int = 10,
                        min_time: float = 0.4) -> list[dict]:
    """The env's frames per second (plants x control steps / s) of ``recipes/kolmogorov.yaml``'s plant
    (an action every 10 solver steps of 0.01), random actions, at each batch."""
    rows = []
    for batch in batches:
        env = _plant_env(N, batch, lattice)
        env.set_seed(0)
        rate = best_rate(lambda: env.rollout(steps, break_when_any_done=False), batch * steps, min_time=min_time)
        rows.append({"N": N, "batch": batch, "frames_per_s": rate, "solver_steps_per_s": rate * env.control_interval})
    return rows


def kolmogorov_apg_row(N: int = 64, batch: int = 16, horizon: float = 10.0, lattice: int = 8) -> dict:
    """One APG iteration through the 2D plant: the local actor (3 x 3 probes and their setpoint, [32, 32]
    tanh) in the closed loop from ``batch`` starts over ``horizon`` time units, the mean log distance
    back-propagated into it (the solver's default gradient in a box: checkpointed FFT steps). Seconds of
    the forward and the backward, and the process's peak resident memory (GB) after it."""
    env = _plant_env(N, batch, lattice)
    agents = ActuatorAgents.for_plant(env.plant, window=3, setpoint=True)
    torch.manual_seed(0)
    policy = AgentsPolicy.of(agents, LocalActorNet(agents.n_agents, agents.width, [32, 32], ["tanh", "tanh"],
                                                   env.action_bound))
    starts = env.initial.sample(batch, torch.Generator().manual_seed(0)).reshape(batch, N, N)
    steps = int(round(horizon / env.plant.control_dt))
    t0 = time.perf_counter()
    traj = closed_loop(env.plant, starts, steps=steps, policy=policy, grad=True)
    loss = torch.log(traj.distances + 1e-3).mean()
    t1 = time.perf_counter()
    loss.backward()
    t2 = time.perf_counter()
    return {"N": N, "batch": batch, "horizon": horizon, "forward_s": t1 - t0, "backward_s": t2 - t1,
            "iteration_s": t2 - t0, "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6}


def kolmogorov_suite(sizes=KOLMOGOROV_SIZES, batches=KOLMOGOROV_BATCHES, dtypes=KOLMOGOROV_DTYPES,
                     with_peers: bool = True, min_time: float = 0.4, env_N: int = 64, env_batches=(1, 16),
                     apg_batch: int = 16, apg_horizon: float = 10.0, lattice: int = 8) -> dict:
    """``bench 2d``: the solver's rows beside exponax (:func:`kolmogorov_rows`), the env's frames per
    second (:func:`kolmogorov_env_rows`) and one APG iteration (:func:`kolmogorov_apg_row`)."""
    return {"solver": kolmogorov_rows(sizes, batches, dtypes, with_peers=with_peers, min_time=min_time),
            "env": kolmogorov_env_rows(env_N, env_batches, lattice, min_time=min_time),
            "apg": kolmogorov_apg_row(env_N, apg_batch, apg_horizon, lattice)}


__all__ = ["KOLMOGOROV_BATCHES", "KOLMOGOROV_DTYPES", "KOLMOGOROV_SIZES", "kolmogorov_apg_row", "kolmogorov_env_rows",
           "kolmogorov_rows", "kolmogorov_suite"]
