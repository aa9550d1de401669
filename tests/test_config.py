import pytest

from ks_torchrl.pipeline.config import RecipeError, available_recipes, load_config


def test_target_recipes_share_the_base():
    assert {"E1", "E2", "E3", "smoke", "base"} <= set(available_recipes())
    for target in ("E1", "E2", "E3"):
        cfg = load_config(target)
        assert cfg.env.target == target and cfg.optim.batch_size == 200 and cfg.loss.gamma == 0.99
        assert list(cfg.network.actor_hidden) == [128, 64] and list(cfg.network.critic_hidden) == [256, 128]


def test_overrides_apply():
    cfg = load_config("E2", ["optim.actor_lr=0.0001", "env.num_envs=8", "network.critic_keys=[observation,state]"])
    assert cfg.optim.actor_lr == 1e-4 and cfg.env.num_envs == 8 and list(cfg.network.critic_keys) == ["observation", "state"]


@pytest.mark.parametrize("override,match", [
    ("env.nonsense=1", "env.nonsense"),
    ("optim.batchsize=10", "optim.batchsize"),
    ("env.num_envs=abc", "env.num_envs"),
    ("env.target=E9", "E1, E2, E3"),
    ("loss.algorithm=ppo", "ddpg, td3"),
    ("collector.frames_per_batch=100", "multiple of env.num_envs"),
    ("loss.gamma=1.5", "loss.gamma"),
    ("env.distance_cost=-1", "env.distance_cost=-1"),
    ("loss.n_steps=0", "loss.n_steps=0"),
    ("nokey", "key=value"),
])
def test_bad_overrides_fail_naming_the_key(override, match):
    with pytest.raises(RecipeError, match=match):
        load_config("E2", [override])


@pytest.mark.parametrize("target", ["E1", "E2", "E3"])
def test_default_plant_is_the_variance_reading_and_seed_recipes_keep_the_first(target):
    assert load_config(target).env.actuator_normalisation == "variance"
    seed = load_config(f"{target}_seed")
    assert seed.env.actuator_normalisation == "seed" and seed.env.target == target
    assert load_config("E1_peak").env.actuator_normalisation == "peak"


def test_unknown_recipe_lists_recipes():
    with pytest.raises(RecipeError, match="valid recipes: E1, E1_peak, E1_seed, E2, E2_seed, E3, E3_seed, base"):
        load_config("E7")


def test_bad_key_in_recipe_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: base\nname: bad\nenv:\n  tagret: E2\n")
    with pytest.raises(RecipeError, match="tagret"):
        load_config(str(bad))
