import pytest
from omegaconf import OmegaConf

from ks_torchrl.pipeline.config import RecipeError, available_recipes, load_config, saved_config


def test_target_recipes_share_the_base():
    assert {"E1", "E2", "E3", "smoke", "base"} <= set(available_recipes())
    for target in ("E1", "E2", "E3"):
        cfg = load_config(target)
        assert cfg.env.target == target and cfg.optim.batch_size == 200 and cfg.loss.gamma == 0.99
        assert list(cfg.network.critic_hidden) == [256, 128]
        assert list(cfg.network.actor_hidden) == [512, 512]   # the distilled student
        assert list(load_config(f"{target}_sensors").network.actor_hidden) == [128, 64]   # the paper's actor


def test_overrides_apply():
    cfg = load_config("E2_sensors", ["optim.actor_lr=0.0001", "env.num_envs=8", "network.critic_keys=[observation,state]"])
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
        load_config("E2_sensors", [override])


@pytest.mark.parametrize("seed, named", [("-1", "seed=-1"), ("1.5", "'1.5'"), ("abc", "'abc'"), ("true", "'True'")])
def test_bad_seed_fails_naming_the_value(seed, named):
    """numpy's generators refuse a negative seed: refused here, before a run starts."""
    with pytest.raises(RecipeError, match="seed") as err:
        load_config("smoke", [f"seed={seed}"])
    assert named in str(err.value) and "\n" not in str(err.value)


def test_bad_seed_in_a_recipe_file_and_good_seeds_load(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: smoke\nname: bad\nseed: -3\n")
    with pytest.raises(RecipeError, match="^seed=-3 must be a non-negative integer$"):
        load_config(str(bad))
    assert [load_config("smoke", [f"seed={seed}"]).seed for seed in (0, 7)] == [0, 7]


@pytest.mark.parametrize("target", ["E1", "E2", "E3"])
def test_default_plant_is_the_variance_reading_and_std_recipes_keep_the_first(target):
    assert load_config(target).env.actuator_normalisation == "variance"
    std = load_config(f"{target}_std")
    assert std.env.actuator_normalisation == "std" and std.env.target == target and std.name == f"{target}_std"
    assert load_config("E1_peak").env.actuator_normalisation == "peak"


def test_unknown_recipe_lists_recipes():
    with pytest.raises(RecipeError, match="valid recipes: E1, E1_memory, E1_peak, E1_sensors, E1_state, E1_std, E1_teacher, E2, E2_sensors, "
                                          "E2_state, E2_std, E2_teacher, E3, E3_sensors, E3_state, E3_std, E3_teacher, "
                                          "K40, K40_32, K40_box2, K40_easy, K40_easy_32, K40_shear, L176_E2, L200, L200_ddpg, L220_E2, L22_E2_local, L22_local, L300, L500, L88_E2, base"):
        load_config("E7")


def test_old_normalisation_name_in_an_override_or_recipe_says_it_was_renamed(tmp_path):
    with pytest.raises(RecipeError, match="^env.actuator_normalisation=seed was renamed to std") as err:
        load_config("E2_sensors", ["env.actuator_normalisation=seed"])
    assert "\n" not in str(err.value)
    old = tmp_path / "old.yaml"
    old.write_text("base: E2\nname: old\nenv:\n  actuator_normalisation: seed\n")
    with pytest.raises(RecipeError, match="renamed to std"):
        load_config(str(old))
    assert load_config("E2_sensors", ["env.actuator_normalisation=std"]).env.actuator_normalisation == "std"


def test_saved_config_maps_the_old_normalisation_name():
    """A policy file or checkpoint saved before the rename says "seed": it loads as "std"."""
    saved = OmegaConf.to_container(load_config("E2_std"))
    saved["env"]["actuator_normalisation"] = "seed"
    cfg = saved_config(saved)
    assert cfg.env.actuator_normalisation == "std"
    assert saved["env"]["actuator_normalisation"] == "seed"   # the caller's dict is left as it was
    for name in ("variance", "peak", "area", "std"):
        saved["env"]["actuator_normalisation"] = name
        assert saved_config(saved).env.actuator_normalisation == name
    saved["env"].pop("actuator_normalisation")               # older still: the key's default
    assert saved_config(saved).env.actuator_normalisation == "std"


def test_old_policy_file_loads_with_the_new_name(tmp_path):
    import torch
    from ks_torchrl.pipeline.evaluate import load_policy, shipped_policy

    ckpt = torch.load(shipped_policy("E2_std"), map_location="cpu", weights_only=False)
    assert ckpt["config"]["env"]["actuator_normalisation"] == "std"
    ckpt["config"]["env"]["actuator_normalisation"] = "seed"                # as written before the rename
    torch.save(ckpt, tmp_path / "old.pt")
    cfg, actor, _ = load_policy(tmp_path / "old.pt")
    assert cfg.env.actuator_normalisation == "std" and cfg.env.target == "E2"
    for key, value in actor.state_dict().items():
        assert torch.equal(value, ckpt["actor"][key])


def test_shipped_policies_name_only_current_normalisations():
    import torch
    from ks_torchrl.pipeline.evaluate import shipped_policy
    from ks_torchrl.solver.actuation import NORMALISATIONS

    for name in ("E1", "E2", "E3", "E1_std", "E2_std", "E3_std", "burgers"):
        ckpt = torch.load(shipped_policy(name), map_location="cpu", weights_only=False)
        assert ckpt["config"]["env"]["actuator_normalisation"] in NORMALISATIONS, name
        if name.endswith("_std"):
            assert ckpt["config"]["env"]["actuator_normalisation"] == "std", name


def test_bad_key_in_recipe_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: base\nname: bad\nenv:\n  tagret: E2\n")
    with pytest.raises(RecipeError, match="tagret"):
        load_config(str(bad))
