"""Gymnasium ids of the shipped control problems; importing this module registers them.

``ks_torchrl/KS-E1-v0``, ``ks_torchrl/KS-E2-v0``, ``ks_torchrl/KS-E3-v0`` (the KS equation to the
equilibrium E1, E2 or E3) and ``ks_torchrl/Burgers-v0`` (the reaction-Burgers equation to
:math:`v = 0`, :mod:`ks_torchrl.envs.burgers`). Each is one unbatched plant with the settings its
recipe trains with (:data:`SETTINGS`, from ``recipes/base.yaml`` and the target's recipe): variance
actuator normalisation, an action held 5 solver steps (0.25 time units), actions in
:math:`[-0.5, 0.5]^4`, the reward :math:`-0.1[\\log(d + 0.01) + c|a|^2]` (:math:`c` = 0.5, 0.1 for E3),
starts from the training attractor bank, and episodes of ``horizon`` = 400 actions (100 time
units; the env truncates them itself, no ``TimeLimit``). Keyword arguments of
``gymnasium.make`` replace any of them (``horizon=``, ``action_bound=``, ``bank_seed=``, ...).

The observation is the 4 sensor readings (float32); ``info["distance"]`` is the RMS distance to
the target, which a controller does not measure. Needs the optional ``gymnasium`` package
(``pip install -e ".[gym]"``).

Examples:
    >>> import gymnasium
    >>> import ks_torchrl.envs.gym
    >>> env = gymnasium.make("ks_torchrl/KS-E2-v0")
    >>> env.observation_space, env.action_space
    (Box(-3.4028235e+38, 3.4028235e+38, (4,), float32), Box(-0.5, 0.5, (4,), float32))
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, obs.dtype, sorted(info)
    ((4,), dtype('float32'), ['distance'])
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    >>> type(reward).__name__, terminated, truncated
    ('float', False, False)
    >>> from gymnasium.utils.env_checker import check_env
    >>> check_env(env.unwrapped)
"""
from __future__ import annotations

from functools import partial

import gymnasium
import torch
from torchrl.envs.libs._gym_utils import _TorchRLGymnasiumWrapper

from ..plant.rewards import REWARDS, WithActionCost
from .make import TRAIN_BANK_SEED
from .systems import PLANE_KEYS, get_system

#: The recipes' env settings shared by every id (recipes/base.yaml; tests/envs/test_gym.py checks them).
COMMON = dict(actuator_normalisation="variance", control_interval=5, action_bound=0.5, reward="log_distance",
              reward_scale=0.1, divergence_threshold=10.0, divergence_penalty=-100.0, scheme="sirk3", horizon=400)

#: Per id: the system, target and the settings of its recipe that differ from :data:`COMMON`.
SETTINGS = {
    "ks_torchrl/KS-E1-v0": dict(COMMON, system="ks", target="E1", action_cost=0.5),
    "ks_torchrl/KS-E2-v0": dict(COMMON, system="ks", target="E2", action_cost=0.5),
    "ks_torchrl/KS-E3-v0": dict(COMMON, system="ks", target="E3", action_cost=0.1),
    "ks_torchrl/Burgers-v0": dict(COMMON, system="burgers", target="E0", action_cost=0.5),
    # recipes/kolmogorov.yaml: an action every 0.1 time units, 1000 of them (100 time units, as eval.t_end)
    "ks_torchrl/Kolmogorov-v0": dict(COMMON, system="kolmogorov", target="laminar", actuator_normalisation="peak",
                                     control_interval=10, action_bound=3.0, action_cost=0.0, divergence_threshold=100.0,
                                     scheme="etdrk2", horizon=1000),
}


def make_plant_env(system: str = "ks", target: str = "E2", reward: str = "log_distance", reward_scale: float = 0.1,
                   action_cost: float = 0.5, bank_seed: int = TRAIN_BANK_SEED, scheme: str = "sirk3", **kwargs):
    """The unbatched TorchRL env of ``system`` (without the state, so the observation is the sensors and
    the distance) that each id wraps: starts from the attractor bank ``bank_seed``, the recipe's reward
    ``reward_scale * reward - reward_scale * action_cost * |a|^2``; ``kwargs`` go to the env class."""
    sys_ = get_system(system)
    rew = REWARDS[reward](reward_scale)
    if action_cost > 0:
        rew = WithActionCost(rew, reward_scale * action_cost)
    plane = {k: v for k, v in kwargs.items() if k in PLANE_KEYS} if sys_.plane else {}   # a box's bank: its grid
    return sys_.env_class(target=target, batch_size=(), scheme=scheme, initial=sys_.initial_bank(bank_seed, scheme, **plane),
                          reward=rew, include_state=False, **kwargs)


class GymnasiumEnv(_TorchRLGymnasiumWrapper):
    """TorchRL's gymnasium wrapper (the env that ``EnvBase.register_gym`` registers), mended where
    ``gymnasium.utils.env_checker.check_env`` fails it (TorchRL 0.14.1, gymnasium 1.4.0):

    * ``reset(seed=...)`` also seeds ``np_random`` (``gymnasium.Env.reset``): TorchRL's reset seeds
      only the TorchRL env, and the checker asserts that ``np_random`` follows the seed. A first
      reset without a seed seeds the TorchRL env from ``np_random`` (OS entropy), so unseeded envs
      differ, as in gymnasium.
    * The observation is the sensor array (a ``Box``), not a ``Dict`` that holds the distance to the
      target beside the sensors: the distance goes to ``info["distance"]`` (``info_keys``).
    * ``step`` returns a Python ``float`` reward and ``bool`` flags; TorchRL returns arrays of shape
      ``(1,)``, and the checker asserts ``truncated is False``.
    * No ``seed()`` method (TorchRL's is the one gymnasium dropped in favour of ``reset(seed=...)``).

    ``register_gym`` itself cannot be used: it always wraps the env in TorchRL's class, so the ids are
    registered with ``gymnasium.register`` as it does, with this class instead.
    """

    metadata = {"render_modes": []}
    seed = None   # gymnasium dropped ``Env.seed`` (``reset(seed=...)`` seeds); the checker warns on one

    def __init__(self, **kwargs):
        super().__init__(to_numpy=True, info_keys=["distance"], **kwargs)
        self.observation_space = self.observation_space["observation"]
        self._torchrl_seeded = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        gymnasium.Env.reset(self, seed=seed)
        if seed is None and not self._torchrl_seeded:
            seed = int(self.np_random.integers(2**31))
        self._torchrl_seeded = True
        obs, info = super().reset(seed=seed, options=options)
        return obs["observation"], info

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(torch.as_tensor(action, dtype=torch.float32))
        return obs["observation"], float(reward.item()), bool(terminated.item()), bool(truncated.item()), info


def register(env_id: str, **settings) -> None:
    """Register ``env_id`` as the mended TorchRL wrapper of :func:`make_plant_env` with ``settings``."""
    gymnasium.register(id=env_id, entry_point=partial(GymnasiumEnv, entry_point=make_plant_env, **settings))


for _id, _settings in SETTINGS.items():
    register(_id, **_settings)

__all__ = ["COMMON", "GymnasiumEnv", "SETTINGS", "make_plant_env", "register"]
