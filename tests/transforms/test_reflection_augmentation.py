"""ReflectionAugmentation: mirrored replay rows are transitions of the plant itself."""
import pytest
import torch
from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer, TensorDictReplayBuffer

from ks_torchrl.agents.ddpg import make_buffer
from ks_torchrl.envs import make_env
from ks_torchrl.pipeline.config import load_config
from ks_torchrl.plant.symmetry import reflect, reflect_actions, reflect_readings
from ks_torchrl.transforms import ReflectionAugmentation


def _transitions(n_envs=4, steps=3):
    cfg = load_config("E2_sensors", [f"env.num_envs={n_envs}"])          # 8-frame history, full state for the critic
    env = make_env(cfg, seed=0)
    gen = torch.Generator().manual_seed(1)
    td = env.reset()
    rows = []
    for _ in range(steps):
        td["action"] = 0.5 * (2 * torch.rand(n_envs, 4, generator=gen, dtype=torch.float32) - 1)
        td = env.step(td)
        rows.append(td.select("observation", "state", "action", ("next", "observation"), ("next", "state"),
                              ("next", "reward"), ("next", "done")).clone())
        td = env.step_mdp(td) if hasattr(env, "step_mdp") else td["next"]
    return env, torch.cat(rows)


def test_mirrored_rows_are_transitions_of_the_plant():
    env, data = _transitions()
    base = env.base_env
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(len(data)), batch_size=len(data),
                                transform=ReflectionAugmentation(p=1.0, seed=0))
    rb.extend(data)
    stored = rb.storage.get(slice(0, len(data))).clone()
    sample = rb.sample()
    src = stored[sample["index"]]
    # every row mirrored; the mirrored state advanced by the mirrored action is the mirrored next state
    torch.testing.assert_close(sample["state"], reflect(src["state"]))
    torch.testing.assert_close(sample["action"], reflect_actions(src["action"]))
    forcing = base.actuators.forcing(sample["action"].to(torch.float64))
    advanced = base.solver.advance(sample["state"].to(torch.float64), base.control_interval, forcing)
    # (the rows hold float32 states: agreement to float32 rounding; a wrong actuator map is off by ~1e-2)
    torch.testing.assert_close(advanced, sample["next", "state"].to(torch.float64), rtol=0, atol=2e-5)
    # the sensor history the actor sees is the plant's sensors of the mirrored states
    last = sample["next", "observation"][..., -4:]
    torch.testing.assert_close(last.to(torch.float64), base.sensors(advanced), rtol=0, atol=1e-5)
    torch.testing.assert_close(sample["observation"], reflect_readings(src["observation"]))
    # rewards (the targets are mirror-invariant) and done flags unchanged; the storage untouched
    assert torch.equal(sample["next", "reward"], src["next", "reward"])
    assert torch.equal(rb.storage.get(slice(0, len(data))).get("state"), stored["state"])


def test_share_of_mirrored_rows_and_priorities_of_the_stored_rows():
    _, data = _transitions(n_envs=8, steps=4)
    rb = TensorDictPrioritizedReplayBuffer(alpha=0.6, beta=0.4, storage=LazyTensorStorage(len(data)),
                                           batch_size=512, priority_key="td_error",
                                           transform=ReflectionAugmentation(p=0.5, seed=3))
    rb.extend(data)
    sample = rb.sample()
    src = rb.storage.get(slice(0, len(data)))[sample["index"]]
    same = (sample["state"] == src["state"]).all(-1)
    mirrored = (sample["state"] == reflect(src["state"])).all(-1)
    assert bool((same | mirrored).all())
    assert 0.4 < float(mirrored.float().mean()) < 0.6
    idx = sample["index"][mirrored]
    sample.set("td_error", torch.full(sample.batch_size, 5.0))
    rb.update_tensordict_priority(sample)      # the index still names the stored row of a mirrored sample
    tree = torch.tensor([rb.sampler._sum_tree[int(i)] for i in idx])
    torch.testing.assert_close(tree, torch.full_like(tree, 5.0 ** 0.6), rtol=1e-4, atol=0)


def test_training_with_mirrored_samples_runs(tmp_path):
    from ks_torchrl.pipeline.train import train

    result = train("smoke", [f"run_dir={tmp_path}", "logger.backend=none", "buffer.reflect=0.5"], log=lambda *a: None)
    assert result["updates"] > 0 and result["n"] == 3


def test_recipe_key_wires_the_buffer_and_bad_values_fail():
    plain = make_buffer(load_config("smoke"))._transform
    assert plain is None or len(plain) == 0
    transform = make_buffer(load_config("smoke", ["buffer.reflect=0.5"]))._transform[0]
    assert isinstance(transform, ReflectionAugmentation) and transform.p == 0.5
    from ks_torchrl.pipeline.config import RecipeError
    with pytest.raises(RecipeError, match="buffer.reflect=1.5"):
        load_config("E2_sensors", ["buffer.reflect=1.5"])
    with pytest.raises(RecipeError, match="env.system=ks"):
        load_config("burgers", ["buffer.reflect=0.5"])
    with pytest.raises(ValueError, match="p must be a probability"):
        ReflectionAugmentation(p=-0.1)
