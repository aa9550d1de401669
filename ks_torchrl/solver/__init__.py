"""Spectral grid, semilinear PDEs, time-stepping schemes, actuators and sensors, invariant solutions."""
from .actuation import GaussianActuators, GaussianSensors, PointSensors, evenly_spaced, lattice
from .grid import POINTS_PER_LENGTH, SpectralGrid, grid_points
from .navier_stokes import KolmogorovFlow, VelocityProbes, exponax_dealias_mask
from .pde import PDE, Burgers, KuramotoSivashinsky, SemilinearPDE
from .shear import HYDROGYM_MODES, ShearActuators
from .schemes import ARS443, ETDRK2, ETDRK4, KAR_SIRK3, SCHEMES, IMEXRungeKutta, Scheme, StagePlan
from .solver import SpectralSolver, ks_solver

__all__ = [
    "ARS443", "Burgers", "ETDRK2", "ETDRK4", "KolmogorovFlow", "PDE", "VelocityProbes", "exponax_dealias_mask",
    "GaussianActuators", "GaussianSensors", "IMEXRungeKutta", "KAR_SIRK3",
    "KuramotoSivashinsky", "PointSensors", "SCHEMES", "Scheme", "SemilinearPDE", "SpectralGrid",
    "HYDROGYM_MODES", "ShearActuators",
    "POINTS_PER_LENGTH", "SpectralSolver", "StagePlan", "evenly_spaced", "grid_points", "ks_solver", "lattice",
]
