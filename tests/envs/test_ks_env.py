import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from ks_torchrl.solver import solutions
from ks_torchrl.envs import AttractorBank, KuramotoSivashinskyEnv, rms_distance


def make(**kw):
    env = KuramotoSivashinskyEnv(**kw)
    env.set_seed(0)
    return env


@pytest.mark.parametrize("batch", [(), (1,), (16,)])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_check_env_specs(batch, dtype):
    check_env_specs(make(batch_size=batch, dtype=dtype))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_check_env_specs_cuda():
    env = make(batch_size=(4,), device="cuda")
    check_env_specs(env)
    assert env.reset()["state"].device.type == "cuda"


def rollout_with(env, actions):
    td = env.reset()
    states = [td["state"]]
    for a in actions:
        td["action"] = a
        td = env.step(td)["next"]
        states.append(td["state"])
    return torch.stack(states)


def test_same_seed_same_trajectories_other_seed_differs():
    actions = 0.5 * (2 * torch.rand(5, 4, 4) - 1)
    a = rollout_with(make(batch_size=(4,)), actions)
    b = rollout_with(make(batch_size=(4,)), actions)
    env = KuramotoSivashinskyEnv(batch_size=(4,))
    env.set_seed(1)
    c = rollout_with(env, actions)
    assert torch.equal(a, b)
    assert not torch.allclose(a[0], c[0])


def test_initial_states_zero_mean_and_banks_disjoint():
    env = make(batch_size=(32,))
    td = env.reset()
    assert float(td["state"].mean(-1).abs().max()) < 1e-12
    train, test = AttractorBank(seed=0).bank, AttractorBank(seed=1).bank
    assert torch.cdist(train, test).min() > 1e-3
    # bank states lie on the attractor: energies near the attractor mean (0.70)
    assert 0.5 < float(0.5 * train.pow(2).mean()) < 0.9


def test_perturbed_solution_initial_condition():
    env = make(batch_size=(8,), initial="E0", initial_noise=1e-4)
    v = env.reset()["state"]
    rms = v.pow(2).mean(-1).sqrt()
    assert torch.all((rms > 5e-5) & (rms < 2e-4))


def test_step_is_solver_advance_with_actuator_forcing():
    env = make(batch_size=(3,))
    td = env.reset()
    v0 = td["state"].clone()
    action = torch.tensor([[0.1, -0.2, 0.3, 0.0]] * 3)
    td["action"] = action
    out = env.step(td)["next"]
    g = env.actuators.forcing(action.double())
    expected = env.solver.advance(v0, env.control_interval, g)
    assert torch.allclose(out["state"], expected, atol=1e-12)
    assert torch.allclose(out["distance"].double(), rms_distance(expected, env.target), atol=1e-6)
    assert torch.allclose(out["reward"], -out["distance"])
    assert torch.allclose(out["observation"].double(), env.sensors(expected), atol=1e-6)


def test_fourier_amplitudes_translation_invariant():
    env = make()
    v = torch.from_numpy(solutions.load()["E2"][0])
    shifted = torch.from_numpy(solutions.shift(v.numpy(), 3.7, 22.0))
    a, b = env._observe(v)["fourier"], env._observe(shifted)["fourier"]
    assert torch.allclose(a, b, atol=1e-6)
    np.testing.assert_allclose(a.numpy(), 2 * np.abs(np.fft.rfft(v.numpy()))[1:4] / 64, atol=1e-6)


def test_partial_reset_resets_only_masked_plants():
    env = make(batch_size=(3,))
    td = env.reset()
    td["action"] = torch.zeros(3, 4)
    td = env.step(td)["next"]
    before = td["state"].clone()
    mask = torch.tensor([[False], [True], [False]])
    out = env.reset(TensorDict({"_reset": mask}, batch_size=[3]))
    # TorchRL semantics: the output of a partial reset is meaningful for the reset plants only;
    # the others keep running from their current state.
    assert torch.equal(env._state[[0, 2]], before[[0, 2]])
    assert torch.equal(out["state"][1], env._state[1]) and not torch.allclose(env._state[1], before[1])
    assert env.time_steps.squeeze(-1).tolist() == [1, 0, 1]


def test_non_finite_action_names_plants_and_steps_nothing():
    env = make(batch_size=(4,))
    td = env.reset()
    state = env._state.clone()
    action = torch.zeros(4, 4)
    action[2, 1] = float("nan")
    action[3, 0] = float("inf")
    td["action"] = action
    with pytest.raises(ValueError, match=r"plant\(s\) \[\[2\], \[3\]\]"):
        env.step(td)
    assert torch.equal(env._state, state)


def test_wrong_action_shape_raises():
    env = make(batch_size=(4,))
    env.reset()
    with pytest.raises(ValueError, match=r"shape \(4, 4\)"):
        env._step(TensorDict({"action": torch.zeros(4, 3)}, batch_size=[4]))


def test_out_of_range_clipped_or_rejected():
    env = make(batch_size=(2,))
    td = env.reset()
    v0 = env._state.clone()
    td["action"] = torch.full((2, 4), 5.0)
    clipped = env.step(td)["next", "state"]
    env._state = v0.clone()
    td["action"] = torch.full((2, 4), 0.5)
    assert torch.allclose(env.step(td)["next", "state"], clipped)
    strict = make(batch_size=(2,), out_of_range="raise")
    td = strict.reset()
    td["action"] = torch.tensor([[0.0] * 4, [0.0, 0.7, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"plant\(s\) \[\[1\]\]"):
        strict.step(td)


def test_divergence_terminates_with_penalty_and_no_non_finite_values():
    env = make(batch_size=(2,), divergence_penalty=-50.0)
    td = env.reset()
    blow_up = env._state.clone()
    blow_up[0] = 1e30 * torch.sin(2 * math.pi * 5 * env.solver.grid.x / 22)
    env._state = blow_up
    td["action"] = torch.zeros(2, 4)
    assert not torch.isfinite(env.solver.advance(blow_up, env.control_interval)).all()
    out = env.step(td)["next"]
    assert torch.equal(out["state"][0], blow_up[0])  # frozen at its last state
    assert out["terminated"].squeeze(-1).tolist() == [True, False]
    assert float(out["reward"][0]) == -50.0
    for key in ("state", "observation", "distance", "reward", "fourier"):
        assert torch.isfinite(out[key]).all(), key


def test_distance_threshold_and_horizon():
    env = make(batch_size=(2,), divergence_threshold=0.5, target="E2")
    out = env.rollout(1)
    assert out["next", "terminated"].all()  # attractor states are further than 0.5 from E2
    env = make(batch_size=(2,), horizon=3)
    out = env.rollout(5, break_when_any_done=False)
    assert out["next", "truncated"][:, 2].all() and not out["next", "truncated"][:, 1].any()


def test_target_by_name_and_bad_names():
    env = make(target="E3")
    assert torch.allclose(env.target, torch.from_numpy(solutions.load()["E3"][0]))
    with pytest.raises(ValueError, match="E1, E2, E3"):
        make(target="E5")
    with pytest.raises(ValueError, match="reward"):
        make(reward="cosine")
    with pytest.raises(ValueError, match="control_interval"):
        make(control_interval=0)


def test_dense_solver_env_steps_as_the_fft_env():
    actions = 0.5 * (2 * torch.rand(6, 8, 4) - 1)
    states = []
    for backend in ("fft", "dense"):
        env = make(batch_size=(8,), solver_backend=backend)
        td = env.reset()
        start = td["state"].clone()
        for a in actions:
            td = env.step(td.set("action", a))["next"]
        states.append(td["state"])
    assert float((states[0] - start).abs().max()) > 1e-3   # the plants moved
    torch.testing.assert_close(states[1], states[0], rtol=0, atol=1e-11)
