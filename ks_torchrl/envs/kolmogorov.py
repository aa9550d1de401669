r"""Kolmogorov flow, controlled by a lattice of localised vorticity sources and read by a lattice of probes.

The plant is :class:`~ks_torchrl.solver.KolmogorovFlow` on the box :math:`[0, L_x) \times [0, L_y)`
(Chandler & Kerswell's scaling: Re = 40 and forcing wavenumber n = 4 on :math:`[0, 2\pi]^2` by
default, turbulent), stepped by ETDRK2 (the scheme of exponax's ``KolmogorovFlowVorticity``).

* **Actuators**: an ``m_x x m_y`` lattice of Gaussian vorticity sources at the centres of its cells
  (``lattice_offset=0.5``: on the laminar flow's vorticity nodes, where the local law reads the
  unstable modes; at ``0`` they sit on its extrema, where those modes vanish, and no local gain
  stabilises the laminar state: docs/physics.md), peak 1 (before the mean is
  removed: a source of vorticity in a periodic box has zero mean), of standard deviation
  ``actuator_width`` times the lattice spacing (a quarter by default), one bound on the amplitudes.
  The choice against the curl of localised body forces: a vorticity source acts on the state the
  solver steps, is one Gaussian per actuator, and its amplitude is the vorticity it adds per unit
  time at its centre; the curl of a force is a dipole, whose effect on a local reading has no sign.
* ``actuation="shear"``: instead, HydroGym's actuation (``hydrogym/jax/envs/kolmogorov.py``), global
  body forces :math:`\sum_m a_m \sin(k_m y)\,\mathbf e_x`, one amplitude per entry of ``shear_modes``
  (periods over :math:`L_y`; HydroGym's 4, 5, 6, 7 by default), applied as their curl
  (:class:`~ks_torchrl.solver.ShearActuators`); ``actuator_lattice``, ``actuator_width`` and
  ``lattice_offset`` are not used, the probes' lattice starts at ``sensor_offset`` of a spacing (0:
  at x = y = 0, HydroGym's grid points ``[::8, ::8]``), and the actuators have no cells (no
  ``local_distance``, no per-actuator agents).
* **Sensors**: an ``m_x x m_y`` lattice of point vorticity probes (exact spectral interpolation,
  off-grid allowed), at the actuators (``sensor_offset=0``) or staggered from them by half a spacing
  (``0.5``); ``sensor_sigma > 0`` averages the vorticity with a Gaussian instead;
  ``sensor_kind="u"``, ``"v"`` or ``"speed"`` reads a velocity component or :math:`|\mathbf u|`
  (:class:`~ks_torchrl.solver.navier_stokes.VelocityProbes`).
* **Target**: the laminar state :math:`\omega_L = -\chi n \cos(n y)/(\nu n^2 + \alpha)` (``"laminar"``).
* **Starts**: :class:`TurbulentStates`, a bank of turbulent states from uncontrolled runs
  started near the laminar state, cached on disk as the KS banks are.
"""
from __future__ import annotations

import math

import torch

from ..plant import Plant
from ..plant.initial import FixedState, InitialCondition, cached_bank
from ..plant.rewards import resolve_reward
from ..solver import (HYDROGYM_MODES, GaussianActuators, GaussianSensors, KolmogorovFlow, PointSensors, ShearActuators,
                      SpectralSolver, lattice)
from ..solver.navier_stokes import VelocityProbes
from .spectral import SpectralPDEEnv

TARGETS = ("laminar",)
#: What the probes read: the vorticity (point or Gaussian average), a velocity component, or the speed.
SENSOR_KINDS = ("vorticity", "u", "v", "speed")
#: How the flow is actuated: a lattice of Gaussian vorticity sources, or HydroGym's global shear modes.
ACTUATIONS = ("lattice", "shear")

#: The plane keys of a recipe's ``env`` section (``env.<key>``) and their defaults: what a plane
#: system's env class takes.
PLANE_KEYS = {"Re": 40.0, "forcing_wavenumber": 4, "drag": 0.0, "box": [2 * math.pi, 2 * math.pi],
              "grid": [64, 64], "actuator_lattice": [8, 8], "actuator_width": 0.25, "lattice_offset": 0.5,
              "sensor_lattice": [8, 8], "sensor_offset": 0.0, "sensor_kind": "vorticity", "dt": 0.01,
              "bank_transient": 100.0, "bank_sample": 80.0, "actuation": "lattice", "shear_modes": list(HYDROGYM_MODES)}


def kolmogorov_solver(Re: float = 40.0, forcing_wavenumber: int = 4, drag: float = 0.0, box=(2 * math.pi, 2 * math.pi),
                      grid=(64, 64), dt: float = 0.01, scheme: str = "etdrk2", **kwargs) -> SpectralSolver:
    """The solver of Kolmogorov flow on ``box`` (L_x, L_y) with ``grid`` (N_x, N_y) points (FFT backend)."""
    return SpectralSolver(KolmogorovFlow(Re, int(forcing_wavenumber), drag), L=tuple(float(x) for x in box),
                          N=tuple(int(n) for n in grid), dt=dt, scheme=scheme, **kwargs)


def laminar_state(Re: float = 40.0, forcing_wavenumber: int = 4, drag: float = 0.0, box=(2 * math.pi, 2 * math.pi),
                  grid=(64, 64), **_) -> torch.Tensor:
    """The laminar vorticity, float64 ``(N_y, N_x)``."""
    solver = kolmogorov_solver(Re, forcing_wavenumber, drag, box, grid)
    return solver.pde.laminar(solver.grid)


def _turbulent(key) -> torch.Tensor:
    (Re, n, drag, box, grid, dt, scheme, seed, n_trajectories, t_transient, t_sample, every, amplitude) = key
    solver = kolmogorov_solver(Re, n, drag, box, grid, dt, scheme)
    gen = torch.Generator().manual_seed(seed)
    laminar = solver.pde.laminar(solver.grid)
    noise = torch.randn(n_trajectories, *solver.grid.shape, dtype=torch.float64, generator=gen)
    spec = solver.grid.fft(noise) * (solver.grid.wavenumber_norm <= 4)   # smooth: |k| <= 4
    noise = solver.grid.ifft(spec)
    noise = noise / noise.pow(2).mean((-2, -1), keepdim=True).sqrt()
    v = laminar + amplitude * laminar.pow(2).mean().sqrt() * noise
    with torch.no_grad():
        v = solver.advance(v, int(round(t_transient / dt)))
        states = [v]
        for _ in range(int(round(t_sample / every)) - 1):
            v = solver.advance(v, int(round(every / dt)))
            states.append(v)
    bank = torch.stack(states, 1).reshape(-1, solver.grid.n_points)   # trajectory-major
    return bank - bank.mean(-1, keepdim=True)


class TurbulentStates(InitialCondition):
    """Turbulent states of uncontrolled Kolmogorov flow, drawn uniformly (flat ``(n, N_y N_x)``).

    ``n_trajectories`` runs from the laminar state plus a smooth perturbation (RMS ``amplitude``
    times the laminar one, modes :math:`|k| \\le 4`), each sampled every ``every`` time units over
    ``t_sample`` after ``t_transient``; different seeds give different runs. The bank is computed
    on first use and kept on disk (:func:`~ks_torchrl.plant.initial.bank_cache_dir`).
    """

    def __init__(self, Re=40.0, forcing_wavenumber=4, drag=0.0, box=(2 * math.pi, 2 * math.pi), grid=(64, 64),
                 dt=0.01, scheme="etdrk2", seed=0, n_trajectories=16, t_transient=100.0, t_sample=80.0,
                 every=5.0, amplitude=0.3):
        self.key = (float(Re), int(forcing_wavenumber), float(drag), tuple(float(x) for x in box),
                    tuple(int(n) for n in grid), float(dt), scheme, int(seed), int(n_trajectories), float(t_transient),
                    float(t_sample), float(every), float(amplitude))
        self._bank = None

    @property
    def bank(self) -> torch.Tensor:
        if self._bank is None:
            grid = self.key[4]
            self._bank = cached_bank(("kolmogorov",) + self.key, grid[0] * grid[1], lambda: _turbulent(self.key))
        return self._bank

    def sample(self, n, generator):
        idx = torch.randint(0, self.bank.shape[0], (n,), generator=generator)
        return self.bank[idx].clone()


class KolmogorovEnv(SpectralPDEEnv):
    """Steer Kolmogorov flow to its laminar state from a lattice of probes (module docstring).

    The state is the vorticity ``(*batch, N_y, N_x)``; actions ``(*batch, m_x m_y)`` (``actuation="shear"``:
    one per shear mode, ``(*batch, len(shear_modes))``); readings ``(*batch, s_x s_y)``, in the lattice's
    order (x fastest).

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> from ks_torchrl.plant import PerturbedState
        >>> start = PerturbedState(laminar_state(grid=(32, 32)).reshape(-1), amplitude=0.5)
        >>> env = KolmogorovEnv(grid=(32, 32), actuator_lattice=(4, 4), sensor_lattice=(4, 4), initial=start,
        ...                     batch_size=[2])
        >>> check_env_specs(env)
        >>> td = env.rollout(3)
        >>> td["next", "state"].shape, td["action"].shape, td["next", "observation"].shape
        (torch.Size([2, 3, 32, 32]), torch.Size([2, 3, 16]), torch.Size([2, 3, 16]))
    """

    def __init__(self, target="laminar", batch_size=(), device=None, Re: float = 40.0, forcing_wavenumber: int = 4,
                 drag: float = 0.0, box=(2 * math.pi, 2 * math.pi), grid=(64, 64), dt: float = 0.01,
                 scheme: str = "etdrk2", dtype=torch.float64, control_interval: int = 10, horizon: int = 400,
                 initial="turbulent", initial_seed: int = 0, reward="distance", actuator_lattice=(8, 8),
                 actuator_width: float = 0.25, lattice_offset: float = 0.5, actuator_normalisation: str = "peak",
                 action_bound: float = 3.0,
                 sensor_lattice=(8, 8), sensor_offset: float = 0.0, sensor_sigma: float = 0.0,
                 sensor_kind: str = "vorticity", actuation: str = "lattice", shear_modes=HYDROGYM_MODES,
                 local_distance: bool = False, divergence_threshold: float = 10.0, divergence_penalty: float = -100.0,
                 out_of_range: str = "clip", include_state: bool = True, solver_backend: str = "fft",
                 compile_solver: bool = False, compile_gradient: bool = False, bank_transient: float = 100.0,
                 bank_sample: float = 80.0):
        if target not in TARGETS:
            raise ValueError(f"unknown target {target!r}; valid targets: {', '.join(TARGETS)}")
        reward = resolve_reward(reward)
        if solver_backend != "fft" or compile_solver:
            raise ValueError(f"Kolmogorov flow runs on the FFT backend uncompiled, got solver_backend={solver_backend!r}, "
                             f"compile_solver={compile_solver!r}")
        solver = kolmogorov_solver(Re, forcing_wavenumber, drag, box, grid, dt, scheme, dtype=dtype, device=device)
        g = solver.grid
        if actuation not in ACTUATIONS:
            raise ValueError(f"unknown actuation {actuation!r}; valid: {', '.join(ACTUATIONS)}")
        if actuation == "shear":
            if local_distance:
                raise ValueError("actuation='shear': global modes have no cells, so no local_distance")
            actuators = ShearActuators(g, tuple(shear_modes))
            sensor_positions = lattice(g.lengths, tuple(sensor_lattice), sensor_offset)
        else:
            spacing = min(length / m for length, m in zip(g.lengths, actuator_lattice))
            actuators = GaussianActuators(g, lattice(g.lengths, tuple(actuator_lattice), lattice_offset),
                                          sigma=actuator_width * spacing, normalisation=actuator_normalisation)
            sensor_positions = lattice(g.lengths, tuple(sensor_lattice), (lattice_offset + sensor_offset) % 1.0)
        if sensor_kind not in SENSOR_KINDS:
            raise ValueError(f"unknown sensor_kind {sensor_kind!r}; valid: {', '.join(SENSOR_KINDS)}")
        if sensor_kind != "vorticity":
            sensors = VelocityProbes(g, sensor_positions, sensor_kind)
        else:
            sensors = (GaussianSensors(g, sensor_positions, sensor_sigma) if sensor_sigma > 0
                       else PointSensors(g, sensor_positions))
        self.target_name = target
        laminar = solver.pde.laminar(g)
        # distances are relative to the laminar amplitude Re / n (the RMS of omega_L times sqrt 2)
        self.distance_scale = float(laminar.pow(2).mean().sqrt() * math.sqrt(2))
        plant = Plant(solver, actuators, sensors, laminar, control_interval=control_interval, action_bound=action_bound)
        if isinstance(initial, str):
            if initial != "turbulent":
                raise ValueError(f"unknown initial condition {initial!r}; valid: 'turbulent', a state tensor "
                                 "or an InitialCondition")
            initial = TurbulentStates(Re, forcing_wavenumber, drag, box, grid, dt, scheme, seed=initial_seed,
                                      t_transient=bank_transient, t_sample=bank_sample)
        elif not isinstance(initial, InitialCondition):
            initial = FixedState(initial)
        super().__init__(plant, initial=initial, reward=reward, horizon=horizon,
                         divergence_threshold=divergence_threshold, divergence_penalty=divergence_penalty,
                         out_of_range=out_of_range, include_state=include_state, batch_size=batch_size,
                         device=solver.device, local_distance=local_distance)


__all__ = ["ACTUATIONS", "KolmogorovEnv", "PLANE_KEYS", "TARGETS", "TurbulentStates", "kolmogorov_solver", "laminar_state"]
