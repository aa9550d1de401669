"""The checks of a recipe's size keys (``env.L``, ``env.N``, the actuator and sensor layout): a grid
that resolves the domain, layouts that fit it, targets that exist at ``L``.

Examples:
    >>> from ks_torchrl.pipeline.config import load_config
    >>> load_config("smoke", ["env.L=200", "env.N=8", "env.target=E0"])
    Traceback (most recent call last):
    ...
    ks_torchrl.pipeline.checks.RecipeError: env.N=8 is too small for env.L=200: at least one grid point per unit length (env.N >= 200; docs/training.md gives N per L)
"""
from __future__ import annotations

from dataclasses import dataclass, field

from omegaconf import OmegaConf

from ..envs.ks import SENSOR_PLACEMENTS
import math

from ..envs.systems import PLANE_KEYS, PLANE_SHARED, SYSTEMS, plane_changes, size_changes
from ..solver.solutions import periods
from .checks import RecipeError, choice, non_negative, positive


@dataclass
class SizeConfig:
    """The ``env`` section's size keys (:class:`~ks_torchrl.pipeline.schema.EnvConfig` has them); the
    defaults are the paper's plant."""

    L: float = 22.0                     # domain length
    N: int = 64                         # grid points (even; at least L; docs/training.md: N per L)
    n_actuators: int = 4                # evenly spaced from x = 0
    actuator_sigma: float = 0.4         # shape width, read as env.actuator_normalisation reads it
    actuator_gain: float = 1.0          # times every shape (Peitz et al. 2024: peak shapes, gain 7.5)
    n_sensors: int = 4
    sensor_placement: str = "staggered"   # staggered (between the actuators) | actuators (at them)
    sensor_sigma: float = 0.0           # 0: point sensors; > 0: Gaussian-weighted local averages


@dataclass
class PlaneConfig:
    """The ``env`` section's plane keys (a flow in a box, ``env.system=kolmogorov``); the defaults are
    Kolmogorov flow at Re = 40, n = 4 on the 2 pi box (:data:`~ks_torchrl.envs.systems.PLANE_KEYS`)."""

    Re: float = 40.0                    # Reynolds number (Chandler & Kerswell: nu = 1 / Re, forcing sin(n y) e_x)
    forcing_wavenumber: int = 4         # n
    drag: float = 0.0                   # linear drag alpha >= 0
    box: list = field(default_factory=lambda: [2 * math.pi, 2 * math.pi])   # [L_x, L_y]
    grid: list = field(default_factory=lambda: [64, 64])                    # [N_x, N_y]
    actuator_lattice: list = field(default_factory=lambda: [8, 8])          # [m_x, m_y] vorticity sources
    actuator_width: float = 0.25        # each source's sigma over the lattice spacing
    lattice_offset: float = 0.5         # both lattices from this fraction of a spacing: 0.5 cell centres, 0 from x = y = 0
    sensor_lattice: list = field(default_factory=lambda: [8, 8])            # [s_x, s_y] vorticity probes
    sensor_offset: float = 0.0          # 0: at the actuators' lattice points; 0.5: staggered by half a spacing
    sensor_kind: str = "vorticity"      # vorticity (env.sensor_sigma > 0: Gaussian averages) | u | v | speed
    dt: float = 0.01                    # the solver's step
    bank_transient: float = 100.0       # the banks of starts: uncontrolled runs, sampled after this long
    bank_sample: float = 80.0           # ... every 5 time units over this long (16 runs a bank)
    actuation: str = "lattice"          # lattice (Gaussian vorticity sources) | shear (HydroGym's sin(k y) e_x forces)
    shear_modes: list = field(default_factory=lambda: [4, 5, 6, 7])         # shear: periods over L_y, one amplitude each


def _pair(key, value, kind) -> list:
    items = list(value) if not isinstance(value, (str, bytes)) and hasattr(value, "__iter__") else None
    if items is None or len(items) != 2 or not all(isinstance(v, kind) and not isinstance(v, bool) for v in items):
        raise RecipeError(f"env.{key}={value!r} must be a pair [x, y] of {'integers' if kind is int else 'numbers'}")
    return items


def check_plane(env) -> None:
    """The ``env`` section's plane keys, each failure one :class:`RecipeError` line naming the key."""
    plane, system = plane_changes(env), SYSTEMS[env.system]
    if plane and not system.plane:
        key = next(iter(plane))
        raise RecipeError(f"env.{key}={plane[key]!r}: system {env.system!r} is not a flow in a box (no plane keys)")
    if not system.plane:
        return
    sized = {k: v for k, v in size_changes(env).items() if k not in PLANE_SHARED}
    if sized:
        key = next(iter(sized))
        raise RecipeError(f"env.{key}={sized[key]!r}: system {env.system!r} is a flow in a box; its size is "
                          f"env.box=[L_x, L_y] and env.grid=[N_x, N_y]")
    box, grid = _pair("box", env.box, (int, float)), _pair("grid", env.grid, int)
    actuators, sensors = _pair("actuator_lattice", env.actuator_lattice, int), _pair("sensor_lattice", env.sensor_lattice, int)
    positive("env", env, ("Re", "forcing_wavenumber", "actuator_width", "dt", "bank_sample"))
    non_negative("env", env, ("bank_transient",))
    if env.bank_sample < 5.0:
        raise RecipeError(f"env.bank_sample={env.bank_sample!r} must be at least 5 (one state every 5 time units)")
    non_negative("env", env, ("drag",))
    if not all(length > 0 and math.isfinite(length) for length in box):
        raise RecipeError(f"env.box={box!r} must hold two positive lengths")
    if not all(n % 2 == 0 and n >= 16 for n in grid):
        raise RecipeError(f"env.grid={grid!r} must hold two even counts of at least 16")
    for key, counts in (("actuator_lattice", actuators), ("sensor_lattice", sensors)):
        if not all(m >= 1 for m in counts):
            raise RecipeError(f"env.{key}={counts!r} must hold two positive counts")
        if any(4 * m > n for m, n in zip(counts, grid)):
            raise RecipeError(f"env.{key}={counts!r} is finer than the grid env.grid={grid!r}: at least 4 grid "
                              f"points per lattice spacing along each axis")
    choice("env.sensor_kind", env.sensor_kind, ("vorticity", "u", "v", "speed"))
    if env.sensor_kind != "vorticity" and env.sensor_sigma > 0:
        raise RecipeError(f"env.sensor_kind={env.sensor_kind} reads points: env.sensor_sigma={env.sensor_sigma!r} "
                          "averages the vorticity only")
    if not 0 <= env.lattice_offset < 1:
        raise RecipeError(f"env.lattice_offset={env.lattice_offset!r} must lie in [0, 1) (a fraction of the spacing: "
                          "0.5 at the cells' centres, 0 from the origin)")
    if not 0 <= env.sensor_offset < 1:
        raise RecipeError(f"env.sensor_offset={env.sensor_offset!r} must lie in [0, 1) (a fraction of the spacing: "
                          "0 at the lattice points, 0.5 staggered)")
    choice("env.actuation", env.actuation, ("lattice", "shear"))
    if env.actuation == "shear":
        modes = list(env.shear_modes)
        if not modes or len(set(modes)) != len(modes) or not all(isinstance(m, int) and not isinstance(m, bool)
                                                                  and 1 <= m and 3 * m < grid[1] for m in modes):
            raise RecipeError(f"env.shear_modes={modes!r} must be distinct integers from 1 to below N_y / 3 "
                              f"(env.grid={grid!r}; periods of sin(k y) over L_y)")
    periods = env.forcing_wavenumber * box[1] / (2 * math.pi)
    if abs(periods - round(periods)) > 1e-6:
        raise RecipeError(f"env.forcing_wavenumber={env.forcing_wavenumber}: cos(n y) is not periodic on "
                          f"L_y={box[1]:g} (n L_y / 2 pi must be an integer)")
    if 3 * env.forcing_wavenumber * box[1] / (2 * math.pi) >= grid[1]:
        raise RecipeError(f"env.forcing_wavenumber={env.forcing_wavenumber} is not resolved by env.grid={grid!r} "
                          f"(n L_y / 2 pi must be below N_y / 3)")
    if 0 < env.sensor_sigma < max(length / n for length, n in zip(box, grid)):
        raise RecipeError(f"env.sensor_sigma={env.sensor_sigma!r} is narrower than the grid spacing: 0 (point "
                          "probes) or a wider average")


def check_size(env) -> None:
    """The ``env`` section's size keys, each failure one :class:`RecipeError` line naming the key."""
    check_plane(env)
    if SYSTEMS[env.system].plane:
        return
    sized = size_changes(env)
    if sized and not SYSTEMS[env.system].sized:
        key = next(iter(sized))
        raise RecipeError(f"env.{key}={sized[key]!r}: system {env.system!r} has no size keys "
                          "(it runs at its own size)")
    positive("env", env, ("L", "N", "n_actuators", "n_sensors", "actuator_sigma", "actuator_gain"))
    non_negative("env", env, ("sensor_sigma",))
    choice("env.sensor_placement", env.sensor_placement, SENSOR_PLACEMENTS)
    if env.N % 2 or env.N < 8:
        raise RecipeError(f"env.N={env.N!r} must be even and at least 8")
    if env.N < env.L:
        raise RecipeError(f"env.N={env.N!r} is too small for env.L={env.L:g}: at least one grid point per unit "
                          f"length (env.N >= {int(-(-env.L // 2) * 2)}; docs/training.md gives N per L)")
    for key in ("n_actuators", "n_sensors"):
        if env[key] > env.N:
            raise RecipeError(f"env.{key}={env[key]!r}: more than the env.N={env.N} grid points")
    if env.sensor_placement == "actuators" and env.n_sensors != env.n_actuators:
        raise RecipeError(f"env.sensor_placement=actuators needs env.n_sensors ({env.n_sensors}) equal to "
                          f"env.n_actuators ({env.n_actuators})")
    if 0 < env.sensor_sigma < env.L / env.N:
        raise RecipeError(f"env.sensor_sigma={env.sensor_sigma!r} is narrower than the grid spacing "
                          f"{env.L / env.N:.3g}: 0 (point sensors) or a wider average")
    if env.system == "ks" and env.target != "E0":
        try:
            periods(env.L)
        except ValueError:
            raise RecipeError(f"env.target={env.target} at env.L={env.L:g}: E1-E3 exist at multiples of 22 "
                              "(tiled); E0 at every L") from None



def check_local(network, cfg) -> None:
    """``network.actor=local``: one agent per actuator (:class:`~ks_torchrl.transforms.ActuatorAgents`),
    trained by the ddpg stage with one-step targets, by the apg stage through the closed loop and by
    the distill stage from a full-state teacher; what it does not support is refused here."""
    choice("network.actor", network.actor, ("dense", "local"))
    choice("network.local_critic", network.local_critic, ("local", "state"))
    for stage, key in (("ddpg", "buffer.reflect"), ("distill", "distill.reflect")):   # plant/symmetry.py's maps
        if stage in cfg.stages and OmegaConf.select(cfg, key, default=0) > 0 and (cfg.env.n_actuators, cfg.env.n_sensors) != (4, 4):
            raise RecipeError(f"{key}={OmegaConf.select(cfg, key)}: the reflection maps the paper's 4 actuators "
                              f"and 4 sensors, not env.n_actuators={cfg.env.n_actuators}, "
                              f"env.n_sensors={cfg.env.n_sensors}; set {key}=0")
    if network.actor != "local":
        return
    system = SYSTEMS[cfg.env.system]
    if not (system.sized or system.plane):
        raise RecipeError(f"network.actor=local: system {cfg.env.system!r} has no actuator layout (a sized or plane system)")
    if system.plane and cfg.env.actuation == "shear":
        raise RecipeError("network.actor=local: env.actuation=shear has global modes, no actuator's neighbourhood "
                          "(network.actor=dense)")
    if system.plane:
        side = min(cfg.env.sensor_lattice)
        if not 1 <= network.local_window <= side:
            raise RecipeError(f"network.local_window={network.local_window!r} must be from 1 to the {side} sensors "
                              f"of env.sensor_lattice={list(cfg.env.sensor_lattice)}'s shorter side (a k x k window)")
    elif not 1 <= network.local_window <= cfg.env.n_sensors:
        raise RecipeError(f"network.local_window={network.local_window!r} must be from 1 to the "
                          f"{cfg.env.n_sensors} sensors")
    if len(set(network.actor_activations)) != 1:
        raise RecipeError(f"network.actor=local takes one activation for every hidden layer, got "
                          f"network.actor_activations={list(network.actor_activations)}")
    if "distill" in cfg.stages and cfg.distill.state_head > 0:
        raise RecipeError(f"network.actor=local: the distill stage fits the shared actor on the teacher's labels "
                          f"alone; distill.state_head={cfg.distill.state_head} is not supported with it")
    other = [s for s in cfg.stages if s not in ("ddpg", "apg", "teacher", "distill", "pretrain")]
    unsupported = {"stages": other, "network.memory": network.memory != "none", "loss.n_steps": cfg.loss.n_steps > 1, "buffer.reflect": cfg.buffer.reflect > 0,
                   "buffer.slice_len": cfg.buffer.slice_len > 0, "exploration.param_noise": cfg.exploration.param_noise}
    for key, bad in unsupported.items():
        if bad:
            value = other if key == "stages" else OmegaConf.select(cfg, key)
            raise RecipeError(f"network.actor=local trains in the ddpg (one-step targets, OU noise), apg and distill stages: "
                              f"{key}={value} is not supported with it")


@dataclass
class PretrainConfig:
    """The ``pretrain`` stage (pipeline/stages/pretrain.py): the run's actor trained first by another
    recipe on that recipe's own plant (a local policy where it learns best: L = 22 for the tiled
    targets), in ``<run>/pretrain/``, with the run's seed, threads, compilation and logger, then
    ``overrides``; its final weights, rebuilt for the run's plant, start the next stage."""
    recipe: str = ""                    # the recipe that trains the actor first
    overrides: list = field(default_factory=list)   # key=value on that recipe, after the run's settings

    @staticmethod
    def check(p, cfg) -> None:
        if not p.recipe:
            raise RecipeError("pretrain.recipe is empty: name the recipe that trains the actor first")
        for item in p.overrides:
            if "=" not in str(item):
                raise RecipeError(f"pretrain.overrides: {item!r} is not of the form key=value")


__all__ = ["PretrainConfig", "SizeConfig", "check_local", "check_size"]
