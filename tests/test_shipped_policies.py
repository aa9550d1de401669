"""The shipped policies load through the public lookup and hold their targets."""
import pytest
import torch

from ks_torchrl.solver import solutions
from ks_torchrl.envs import PerturbedState
from ks_torchrl.pipeline.evaluate import load_policy, run_policy, shipped_policy


@pytest.mark.parametrize("target", ["E1", "E2", "E3"])
def test_shipped_policy_holds_its_target(target):
    assert shipped_policy(target) is not None
    cfg, actor, critic = load_policy(target)
    assert cfg.env.target == target
    start = PerturbedState(solutions.load()[target][0], amplitude=0.02, max_mode=8)
    res = run_policy(cfg, actor, 4, 20.0, initial=start, critic=critic)
    assert float(res["distance"][:, -1].max()) < 0.1  # held near the target for 20 time units
    assert torch.isfinite(res["value"]).all()


@pytest.mark.parametrize("name, plant", [("L200", None), ("L200", "L500"), ("L200_ddpg", None)])
def test_the_shipped_L200_policies_hold_v0_at_200_and_unchanged_at_500(name, plant):
    cfg, actor, _ = load_policy(name, plant=plant)
    assert (cfg.env.L, cfg.env.n_actuators) == ((200.0, 80) if plant is None else (500.0, 200))
    start = PerturbedState(torch.zeros(cfg.env.N, dtype=torch.float64), amplitude=1.0, max_mode=40)
    res = run_policy(cfg, actor, 2, 5.0, initial=start)
    assert float(res["distance"][:, 0].min()) > 0.5 and float(res["distance"][:, -1].max()) < 0.1


@pytest.mark.parametrize("name", ["K40_easy", "K40"])
def test_the_shipped_kolmogorov_policies_laminarise_the_flow_from_near_the_laminar_state(name):
    """Trained on the 32 x 32 plant, run on the 64 x 64 one: from the laminar state plus 5 % of Re/n
    (smooth noise), it brings the flow below 0.01 of Re/n within 8 time units; uncontrolled, the same
    starts leave it (growth 2.35)."""
    from ks_torchrl.envs.make import target_state

    cfg, actor, _ = load_policy(name)
    assert tuple(cfg.env.grid) == (64, 64) and cfg.env.action_bound == (5.0 if name == "K40_easy" else 3.0)
    start = PerturbedState(target_state(cfg), amplitude=0.5, max_mode=4)
    res = run_policy(cfg, actor, 2, 8.0, initial=start)
    assert float(res["distance"][:, -1].max()) < 0.1
    zero = run_policy(cfg, lambda td: td.set(("agents", "action"), torch.zeros(*td.batch_size, 64, 1)),
                      2, 8.0, initial=start)
    assert float(zero["distance"][:, -1].min()) > 1.0


@pytest.mark.parametrize("plant", [None, "L220_E2"])
def test_the_shipped_L88_E2_policy_holds_the_tiled_E2_at_88_and_unchanged_at_220(plant):
    """Trained at L = 22 and 88 (16 actuators), it holds E2 tiled 4 times from near it (20 time
    units), and tiled 10 times at L = 220 (40 actuators; 10 time units)."""
    from ks_torchrl.envs.make import target_state

    cfg, actor, _ = load_policy("L88_E2", plant=plant)
    assert (cfg.env.L, cfg.env.n_actuators) == ((88.0, 16) if plant is None else (220.0, 40))
    start = PerturbedState(target_state(cfg), amplitude=0.05, max_mode=16)
    res = run_policy(cfg, actor, 2, 20.0 if plant is None else 10.0, initial=start)
    assert float(res["distance"][:, -1].max()) < 0.1
    if plant is None:   # without control the same starts leave it
        zero = run_policy(cfg, lambda td: td.set(("agents", "action"), torch.zeros(*td.batch_size, 16, 1)),
                          2, 20.0, initial=start)
        assert float(zero["distance"][:, -1].min()) > 0.1


def test_uncontrolled_plant_leaves_the_target():
    """Control matters: with zero actuation the same starts drift away from E2."""
    cfg, actor, _ = load_policy("E2")
    start = PerturbedState(solutions.load()["E2"][0], amplitude=0.02, max_mode=8)

    def zero(td):
        td.set("action", torch.zeros(*td.batch_size, 4))
        return td

    res = run_policy(cfg, zero, 4, 40.0, initial=start)
    assert float(res["distance"][:, -1].min()) > 0.1


#: seeds 0-2 of every recipe; the seeds trained from nothing by the teacher stage (the student and its teacher)
FROM_NOTHING = {"E1": (3, 4), "E2": (3, 4), "E3": (3, 4)}
SEEDS = [(t, kind, s) for t in ("E1", "E2", "E3") for kind in ("", "_sensors", "_state") for s in (0, 1, 2)] + \
        [(t, kind, s) for t, seeds in FROM_NOTHING.items() for kind in ("", "_state") for s in seeds]


@pytest.mark.parametrize("target, kind, seed", SEEDS)
def test_every_seed_of_the_default_recipes_is_shipped_and_holds_its_target(target, kind, seed):
    """``seeds/<T>_<seed>``: the final policy of each seed of each default recipe (the spread behind
    the README's mean, min and max), and of the recipes beside it: ``seeds/<T>_sensors_<seed>``
    (without a teacher) and ``seeds/<T>_state_<seed>`` (the full-state teachers)."""
    name = f"seeds/{target}{kind}_{seed}"
    assert shipped_policy(name) is not None, name
    cfg, actor, _ = load_policy(name)
    assert (cfg.env.target, cfg.seed) == (target, seed)
    assert (cfg.network.actor_key == "state") == (kind == "_state")
    if kind == "" and seed in FROM_NOTHING[target]:   # its file records the stage that trained its teacher
        assert list(cfg.stages) == ["teacher", "distill", "apg"] and cfg.distill.teacher == "stage", cfg.stages
    start = PerturbedState(solutions.load()[target][0], amplitude=0.02, max_mode=8)
    res = run_policy(cfg, actor, 2, 10.0, initial=start)
    assert float(res["distance"][:, -1].max()) < 0.1
