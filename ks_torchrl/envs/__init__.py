"""TorchRL environments: a generic periodic spectral PDE env (on a line or in a box), the
Kuramoto-Sivashinsky, reaction-Burgers and Kolmogorov-flow envs built on it, and the registry of
systems the training pipeline knows."""
from .burgers import BurgersEnv, ReactionBurgers
from .kolmogorov import KolmogorovEnv, TurbulentStates
from ..plant.initial import AttractorBank, FixedState, InitialCondition, Mixture, PerturbedState, SettledStates, StateList
from .ks import TARGETS, KuramotoSivashinskyEnv
from ..plant import REWARDS, NegativeDistance, NegativeSquaredDistance, rms_distance
from .spectral import SpectralPDEEnv
from .systems import PLANE_KEYS, SIZE_KEYS, SYSTEMS, System, get_system, register_system
from .make import (BANKS, EVAL_BANK_SEED, FRESH_BANK_SEED, TRAIN_BANK_SEED, VALIDATION_BANK_SEED, bank_seed_of, initial_bank,
                   make_env, size_options, system_options, target_state)

__all__ = ["BANKS", "EVAL_BANK_SEED", "FRESH_BANK_SEED", "TRAIN_BANK_SEED", "VALIDATION_BANK_SEED",
           "bank_seed_of", "initial_bank", "make_env", "size_options", "target_state", "system_options", "PLANE_KEYS", "SIZE_KEYS", "AttractorBank", "BurgersEnv", "KolmogorovEnv",
           "TurbulentStates", "FixedState", "InitialCondition", "KuramotoSivashinskyEnv", "Mixture",
           "NegativeDistance", "NegativeSquaredDistance", "PerturbedState", "REWARDS", "ReactionBurgers", "SYSTEMS",
           "SettledStates", "SpectralPDEEnv", "StateList", "System", "TARGETS", "get_system", "register_system", "rms_distance"]
