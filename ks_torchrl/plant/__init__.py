"""The physics of a control problem without TorchRL: the :class:`Plant` (solver, actuators,
sensors, target, control interval), the one differentiable :func:`closed_loop`, the distance and
the objectives, the env's rewards, the initial-condition samplers and the reflection symmetry."""
from .initial import AttractorBank, FixedState, InitialCondition, Mixture, PerturbedState, SettledStates, StateList
from .objectives import (OBJECTIVE_EPS, OBJECTIVES, REWARD_EPS, first_hit_times, log_distance, objective,
                         rms_distance, soft_time)
from .plant import Plant, Trajectory, closed_loop, frame_histories
from .rewards import REWARDS, NegativeDistance, NegativeLogDistance, NegativeSquaredDistance, WithActionCost, \
    WithDistanceCost

__all__ = ["AttractorBank", "FixedState", "InitialCondition", "Mixture", "NegativeDistance", "NegativeLogDistance",
           "NegativeSquaredDistance", "OBJECTIVES", "OBJECTIVE_EPS", "PerturbedState", "Plant", "REWARDS", "REWARD_EPS",
           "SettledStates", "StateList", "Trajectory", "WithActionCost", "WithDistanceCost", "closed_loop", "first_hit_times", "frame_histories",
           "log_distance", "objective", "rms_distance", "soft_time"]
