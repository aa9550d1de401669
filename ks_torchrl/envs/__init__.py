"""TorchRL environments: a generic periodic spectral PDE env, the Kuramoto-Sivashinsky env and a
reaction-Burgers env built on it, and the registry of systems the training pipeline knows."""
from .burgers import BurgersEnv, ReactionBurgers
from ..plant.initial import AttractorBank, FixedState, InitialCondition, Mixture, PerturbedState, SettledStates, StateList
from .ks import TARGETS, KuramotoSivashinskyEnv
from ..plant import REWARDS, NegativeDistance, NegativeSquaredDistance, rms_distance
from .spectral import SpectralPDEEnv
from .systems import SIZE_KEYS, SYSTEMS, System, get_system, register_system
from .make import (BANKS, EVAL_BANK_SEED, FRESH_BANK_SEED, TRAIN_BANK_SEED, VALIDATION_BANK_SEED, bank_seed_of, initial_bank,
                   make_env, size_options, target_state)

__all__ = ["BANKS", "EVAL_BANK_SEED", "FRESH_BANK_SEED", "TRAIN_BANK_SEED", "VALIDATION_BANK_SEED",
           "bank_seed_of", "initial_bank", "make_env", "size_options", "target_state", "SIZE_KEYS", "AttractorBank", "BurgersEnv", "FixedState", "InitialCondition", "KuramotoSivashinskyEnv", "Mixture",
           "NegativeDistance", "NegativeSquaredDistance", "PerturbedState", "REWARDS", "ReactionBurgers", "SYSTEMS",
           "SettledStates", "SpectralPDEEnv", "StateList", "System", "TARGETS", "get_system", "register_system", "rms_distance"]
