"""Observation and actuation imperfections as TorchRL transforms: sensor noise and delays; the
plant as one group of agents, one per actuator; and the plant's reflection symmetry as a
replay-buffer augmentation.

TorchRL has none of these. They are written on :class:`torchrl.envs.Transform`, so they compose
with TorchRL's own transforms (``CatFrames``, ``ObservationNorm``, ``StepCounter``,
``RewardSum``, ``InitTracker``) in a ``Compose`` in any order.
"""
from .agents import ActuatorAgents, agent_inputs, agent_windows, sensor_windows
from .delay import ActionDelay, ObservationDelay
from .noise import SensorNoise
from .symmetry import ReflectionAugmentation

__all__ = ["ActionDelay", "ActuatorAgents", "agent_inputs", "agent_windows", "sensor_windows", "ObservationDelay", "ReflectionAugmentation", "SensorNoise"]
