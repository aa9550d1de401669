"""StateList: the user's own starts, in order, for `ks-torchrl evaluate starts=`."""
import numpy as np
import pytest
import torch

from ks_torchrl.envs import get_system
from ks_torchrl.plant.initial import FixedState, StateList


def test_bank_states_are_kept_bit_for_bit():
    """The banks are zero-mean to round-off, and removing the mean again changes most rows in their
    last bits (which would change the runs); StateList keeps them exactly."""
    bank = get_system("ks").initial_bank(1, "sirk3").bank
    assert bool((bank - bank.mean(-1, keepdim=True) != bank).any())     # a second subtraction changes bits
    assert torch.equal(StateList(bank).sample(len(bank), None), bank)
    burgers = get_system("burgers").initial_bank(1, "sirk3").bank
    assert torch.equal(StateList(burgers.numpy()).sample(len(burgers), None), burgers)


def test_other_rows_lose_their_mean_like_fixed_state():
    gen = torch.Generator().manual_seed(0)
    states = torch.randn(3, 64, dtype=torch.float64, generator=gen) + 0.3
    out = StateList(states.float().numpy()).sample(3, None)   # float32 data from elsewhere
    assert out.dtype == torch.float64
    assert out.mean(-1).abs().max() < 1e-12
    torch.testing.assert_close(out[1], FixedState(states[1].float()).sample(1, None)[0])


def test_sample_returns_rows_in_order_cycling():
    states = torch.arange(3 * 4, dtype=torch.float64).reshape(3, 4)
    starts = StateList(states)
    rows = torch.cat([starts.sample(2, None), starts.sample(2, None), starts.sample(3, None)])
    expected = states - states.mean(-1, keepdim=True)
    torch.testing.assert_close(rows, expected[[0, 1, 2, 0, 1, 2, 0]])


def test_env_starts_from_the_rows_in_order():
    from ks_torchrl.envs import KuramotoSivashinskyEnv

    bank = get_system("ks").initial_bank(2, "sirk3").bank[:5]
    env = KuramotoSivashinskyEnv(batch_size=[5], initial=StateList(bank))
    env.reset()
    assert torch.equal(env.state, bank)


@pytest.mark.parametrize("states, message", [
    (np.zeros((5, 63)), r"states must have shape \(n, 64\) .* got \(5, 63\)"),
    (np.zeros(64), r"got \(64,\)"),
    (np.zeros((0, 64)), r"got \(0, 64\)"),
    (np.full((2, 64), np.inf), "states must be finite: 128 non-finite value"),
    (np.zeros((2, 64), dtype=complex), "real numbers"),
    (np.zeros((2, 64), dtype=bool), "real numbers")])
def test_bad_states_are_named(states, message):
    with pytest.raises(ValueError, match=message):
        StateList(states, size=64)


def test_the_bank_kept_on_disk_is_the_bank_computed_and_a_bad_file_is_recomputed(tmp_path, monkeypatch):
    from ks_torchrl.plant import initial
    from ks_torchrl.solver import SpectralSolver

    monkeypatch.setenv("KS_TORCHRL_CACHE", str(tmp_path))
    key = (22.0, 64, 0.05, "sirk3", 7, 2, 5.0, 10.0, 5.0)   # a small bank of its own
    initial._attractor_bank.cache_clear()
    first = initial._attractor_bank(*key)
    files = list((tmp_path / "banks").glob("*.pt"))
    assert len(files) == 1
    fresh = initial._settle(SpectralSolver(L=22.0, N=64, dt=0.05, scheme="sirk3"), 7, 2, 5.0, 10.0, 5.0)
    assert torch.equal(first, fresh)
    initial._attractor_bank.cache_clear()
    assert torch.equal(initial._attractor_bank(*key), fresh)          # read back from the file
    files[0].write_bytes(b"truncated")
    initial._attractor_bank.cache_clear()
    assert torch.equal(initial._attractor_bank(*key), fresh)          # recomputed, and rewritten
    assert torch.equal(torch.load(files[0], weights_only=True), fresh)
    monkeypatch.setenv("KS_TORCHRL_CACHE", "off")
    initial._attractor_bank.cache_clear()
    assert torch.equal(initial._attractor_bank(*key[:4], 8, *key[5:]), initial._attractor_bank(*key[:4], 8, *key[5:]))
    assert len(list((tmp_path / "banks").glob("*.pt"))) == 1          # nothing written with the cache off
    initial._attractor_bank.cache_clear()
