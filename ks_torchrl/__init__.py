"""ks_torchrl: deep reinforcement learning control of chaotic PDEs on TorchRL.

The first system is the Kuramoto-Sivashinsky equation of Bucci et al. (2019), "Control of
chaotic systems by deep reinforcement learning". Every name below is imported on first use, so
``import ks_torchrl`` (and a module of it that needs none of them, such as the sweep's trial, run
in each Ray worker) imports neither torch nor TorchRL. The layers: ``docs/architecture.md``.
"""
from importlib import import_module

__version__ = "0.1.0"

_SOLVER = ("ARS443", "Burgers", "ETDRK4", "GaussianActuators", "KAR_SIRK3", "KuramotoSivashinsky",
           "PointSensors", "SemilinearPDE", "SpectralGrid", "SpectralSolver", "ks_solver")

#: Public API: name -> module (imported on first use).
_LAZY = {
    # the solver and the plant
    **dict.fromkeys(_SOLVER, "ks_torchrl.solver"),
    "Plant": "ks_torchrl.plant", "Trajectory": "ks_torchrl.plant", "closed_loop": "ks_torchrl.plant",
    # environments and their parts
    "SpectralPDEEnv": "ks_torchrl.envs", "KuramotoSivashinskyEnv": "ks_torchrl.envs",
    "BurgersEnv": "ks_torchrl.envs", "ReactionBurgers": "ks_torchrl.envs",
    "AttractorBank": "ks_torchrl.envs", "SettledStates": "ks_torchrl.envs", "PerturbedState": "ks_torchrl.envs",
    "FixedState": "ks_torchrl.envs", "Mixture": "ks_torchrl.envs", "InitialCondition": "ks_torchrl.envs",
    "REWARDS": "ks_torchrl.envs", "System": "ks_torchrl.envs", "SYSTEMS": "ks_torchrl.envs",
    "register_system": "ks_torchrl.envs", "make_env": "ks_torchrl.envs",
    # transforms, exploration, baselines
    "SensorNoise": "ks_torchrl.transforms", "ObservationDelay": "ks_torchrl.transforms",
    "ActionDelay": "ks_torchrl.transforms", "ParameterNoiseActor": "ks_torchrl.agents.param_noise",
    "LinearModel": "ks_torchrl.agents.linear", "LQRPolicy": "ks_torchrl.agents.linear",
    "LQGPolicy": "ks_torchrl.agents.linear",
    # pipeline
    "load_config": "ks_torchrl.pipeline.config", "train": "ks_torchrl.pipeline.train",
    "RunFolder": "ks_torchrl.pipeline.run", "APG": "ks_torchrl.agents.apg",
    "evaluate_policy": "ks_torchrl.pipeline.evaluate", "load_policy": "ks_torchrl.pipeline.evaluate",
    "run_policy": "ks_torchrl.pipeline.evaluate", "make_figures": "ks_torchrl.analysis.figures",
    "make_controller": "ks_torchrl.analysis.experiments",
}

__all__ = list(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'ks_torchrl' has no attribute {name!r}")
