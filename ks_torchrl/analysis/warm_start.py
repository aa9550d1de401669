"""A controller as the open-loop optimiser's warm start (``ks-torchrl optimal warm_start=``): the
controller's own actions are the first iterate, so that the reference is at least as good as the
controller on every start, and its own times are set beside the optimum's start by start."""
from omegaconf import DictConfig, OmegaConf

from ..pipeline.evaluate import evaluate_policy, load_policy
from .experiments import make_controller
from .optimal import per_start_ratios

#: The keys of ``env`` that a warm-start policy must share with the optimiser's plant.
PLANT_KEYS = ("system", "target", "actuator_normalisation", "action_bound", "control_interval")


def warm_start_controller(cfg: DictConfig, name: str):
    """``(cfg, policy)`` of the controller a warm start replays: ``lqr``/``lqg`` on ``cfg``'s plant
    (``lqr:<action weight>``, 1 by default), ``proportional:<gain>`` (the local law
    ``a_i = -k (y_i - y_i*)``, e.g. ``proportional:8``), or a
    policy file or shipped target name, which must have been trained on that plant (else a
    ValueError naming the key that differs)."""
    law, _, value = name.partition(":")
    if law in ("lqr", "lqg", "proportional") and (value or law != "proportional"):
        dense = OmegaConf.merge(cfg, {"network": {"actor": "dense"}})   # a law's interface: every sensor, every actuator
        try:
            v = float(value) if value else 1.0
        except ValueError:
            raise ValueError(f"warm_start={name}: {law}:<value> takes a number, e.g. {law}:8") from None
        return dense, (make_controller(law, dense, gain=v) if law == "proportional"
                       else make_controller(law, dense, action_weight=v))
    pcfg, actor, _ = load_policy(name)
    for key in PLANT_KEYS:
        if pcfg.env[key] != cfg.env[key]:
            raise ValueError(f"warm_start={name}: its env.{key}={pcfg.env[key]!r} differs from this run's "
                             f"{cfg.env[key]!r}")
    return pcfg, actor


def against_controller(controller, name: str, n: int, result: dict) -> dict:
    """The controller's own (held) successes and times from the same ``n`` evaluation starts as
    the optimum ``result``, with the per-start ratios of its times to the optimum's."""
    own = evaluate_policy(controller[0], controller[1], n=n)
    return {"name": name, "successes": own["successes"], "time_to_target": own["time_to_target"],
            **per_start_ratios(own["time_to_target"], result["time_to_target"])}
