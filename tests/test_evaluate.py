import torch

from ks_torchrl.pipeline.evaluate import hit_times


def test_hit_time_is_when_distance_stays_below():
    t = torch.arange(6) * 0.25
    d = torch.tensor([[0.5, 0.05, 0.2, 0.05, 0.05, 0.05],   # dips, leaves, then stays: t = 0.75
                      [0.5, 0.4, 0.3, 0.2, 0.05, 0.2],      # ends above: failure
                      [0.05] * 6])                           # always below: t = 0
    assert hit_times(d, t, 0.1) == [0.75, None, 0.0]


def test_policy_saved_before_a_recipe_key_existed_still_loads(tmp_path):
    from ks_torchrl.pipeline.evaluate import load_policy, shipped_policy

    ckpt = torch.load(shipped_policy("E2"), weights_only=False)
    ckpt["config"]["env"].pop("system", None)
    ckpt["config"]["collector"].pop("num_workers", None)
    torch.save(ckpt, tmp_path / "old.pt")
    cfg, actor, _ = load_policy(tmp_path / "old.pt")
    assert cfg.env.system == "ks" and cfg.collector.num_workers == 0


def test_wilson_interval_against_published_values():
    import pytest

    from ks_torchrl.pipeline.evaluate import wilson_interval

    # Newcombe (1998), Stat. Med. 17, 857, table I: 81/263 -> 0.2553-0.3662; 15/148 -> 0.0624-0.1605;
    # 0/10 -> 0-0.2775
    lo, hi = wilson_interval(81, 263)
    assert abs(lo - 0.2553) < 5e-4 and abs(hi - 0.3662) < 5e-4
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and abs(hi - 0.2775) < 5e-4
    lo, hi = wilson_interval(10, 10)
    assert abs(lo - 0.7225) < 5e-4 and abs(hi - 1.0) < 1e-12
    lo, hi = wilson_interval(15, 148)
    assert abs(lo - 0.0624) < 5e-4 and abs(hi - 0.1605) < 5e-4
    with pytest.raises(ValueError, match="successes must be in \\[0, 10\\], got 11"):
        wilson_interval(11, 10)
