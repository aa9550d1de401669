import torch

from ks_torchrl.evaluate import hit_times


def test_hit_time_is_when_distance_stays_below():
    t = torch.arange(6) * 0.25
    d = torch.tensor([[0.5, 0.05, 0.2, 0.05, 0.05, 0.05],   # dips, leaves, then stays: t = 0.75
                      [0.5, 0.4, 0.3, 0.2, 0.05, 0.2],      # ends above: failure
                      [0.05] * 6])                           # always below: t = 0
    assert hit_times(d, t, 0.1) == [0.75, None, 0.0]


def test_policy_saved_before_a_recipe_key_existed_still_loads(tmp_path):
    from ks_torchrl.evaluate import load_policy, shipped_policy

    ckpt = torch.load(shipped_policy("E2"), weights_only=False)
    ckpt["config"]["env"].pop("system", None)
    ckpt["config"]["collector"].pop("num_workers", None)
    torch.save(ckpt, tmp_path / "old.pt")
    cfg, actor, _ = load_policy(tmp_path / "old.pt")
    assert cfg.env.system == "ks" and cfg.collector.num_workers == 0
