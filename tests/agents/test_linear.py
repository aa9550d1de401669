"""LQR/LQG baselines: the Riccati gains stabilise the linearised and the nonlinear plant."""
import numpy as np
import pytest
import torch

from ks_torchrl.solver import solutions
from ks_torchrl.agents.linear import LinearModel, LQGPolicy, LQRPolicy
from ks_torchrl.envs import KuramotoSivashinskyEnv, PerturbedState
from ks_torchrl.pipeline.evaluate import SwitchOn

TARGETS = ("E1", "E2", "E3")


def _env(target, batch=4, amplitude=0.1, seed=0):
    state = solutions.load()[target][0]
    env = KuramotoSivashinskyEnv(target=target, batch_size=[batch], divergence_threshold=1e6,
                                 initial=PerturbedState(state, amplitude, max_mode=8))
    env.set_seed(seed)
    return env


@pytest.fixture(scope="module", params=TARGETS)
def model(request):
    return LinearModel.from_env(_env(request.param))


def test_reduced_model_is_the_jacobian_on_zero_mean_fields(model):
    # the basis is orthonormal, zero mean, and z = reduce(v) reproduces the RMS distance
    n = model.target.shape[-1]
    assert np.allclose(model.basis.T @ model.basis, np.eye(n - 1), atol=1e-12)
    assert np.abs(model.basis.sum(0)).max() < 1e-12
    e = np.random.default_rng(0).standard_normal(n)
    e -= e.mean()
    assert np.isclose(np.linalg.norm(model.reduce(model.target + e)), np.sqrt((e**2).mean()))
    # the open loop keeps the translation mode (eigenvalue 0) and is unstable
    eig = np.linalg.eigvals(model.A)
    assert np.abs(eig).min() < 1e-9
    assert eig.real.max() > 0.09


def test_lqr_gain_stabilises_the_linearised_plant(model):
    K = model.lqr_continuous(1.0)
    assert np.linalg.eigvals(model.A - model.B @ K).real.max() < -0.05
    Ad, Bd = model.discretise()
    assert np.abs(np.linalg.eigvals(Ad)).max() > 1.0
    assert np.abs(np.linalg.eigvals(Ad - Bd @ model.lqr(1.0))).max() < 0.99


def test_kalman_gain_stabilises_the_estimation_error(model):
    Ad, _ = model.discretise()
    L = model.kalman()
    # error of the predictor form: e+ = Ad (I - L C) e
    assert np.abs(np.linalg.eigvals(Ad @ (np.eye(len(Ad)) - L @ model.C))).max() < 1.0


def test_zoh_discretisation_matches_the_solver_on_smooth_perturbations():
    env = _env("E2", batch=1)
    model = LinearModel.from_env(env)
    Ad, Bd = model.discretise()
    gen = torch.Generator().manual_seed(1)
    eps = 1e-6
    v0 = PerturbedState(torch.from_numpy(model.target), eps, max_mode=6).sample(1, gen)[0]
    a = torch.tensor([0.3, -0.2, 0.1, 0.4], dtype=torch.float64) * eps
    solver = env.solver
    v1 = solver.advance(v0, env.control_interval, g=env.actuators.forcing(a)).numpy()
    z0, z1 = model.reduce(v0.numpy()), model.reduce(v1)
    predicted = Ad @ z0 + Bd @ a.numpy()
    # the solver's scheme differs from the exact flow only by its time-discretisation error
    assert np.linalg.norm(predicted - z1) < 1e-3 * np.linalg.norm(z1 - z0 + 1e-30) + 1e-9


@pytest.mark.parametrize("target", TARGETS)
def test_lqr_brings_the_nonlinear_plant_back_from_a_small_perturbation(target):
    env = _env(target)
    policy = LQRPolicy(LinearModel.from_env(env))
    d = env.rollout(240, policy)["next", "distance"][..., 0]     # 60 time units
    assert d[:, 0].min() > 0.05
    assert d[:, -1].max() < 0.01
    # the same run without control leaves the target
    env.set_seed(0)
    free = env.rollout(240, lambda td: td.set("action", torch.zeros(*td.batch_size, 4)))
    assert free["next", "distance"][:, -1, 0].min() > 0.3


def test_a_wrong_sign_or_a_wrong_actuator_matrix_fails():
    env = _env("E2")
    model = LinearModel.from_env(env)
    flipped = LQRPolicy(model)
    flipped.gain.neg_()
    assert env.rollout(240, flipped)["next", "distance"][:, -1, 0].min() > 0.1
    wrong = LinearModel(**{**model.__dict__, "B": np.roll(model.B, 1, axis=1)})
    env.set_seed(0)
    assert env.rollout(240, LQRPolicy(wrong))["next", "distance"][:, -1, 0].max() > 0.1


def test_lqg_from_the_sensors_keeps_its_estimate_in_the_tensordict():
    env = _env("E2")
    policy = LQGPolicy(LinearModel.from_env(env))
    env = env.append_transform(policy.make_tensordict_primer())
    td = env.reset()
    assert torch.equal(td["lqg_estimate"], torch.zeros(4, 63, dtype=torch.float64))
    traj = env.rollout(240, policy, tensordict=td, auto_reset=False)
    assert traj["next", "distance"][:, -1, 0].max() < 0.01
    # the estimate converges to the true reduced deviation
    est = traj["next", "lqg_estimate"][:, 100]
    true = traj["next", "state"][:, 100].numpy()
    z = torch.from_numpy(policy.model.reduce(true))
    assert (est - z).norm(dim=-1).max() < 0.1 * z.norm(dim=-1).max() + 1e-3
    # a partial reset zeroes the estimate of the reset plant only
    last = traj[:, -1]["next"].clone()
    last["lqg_estimate"] = torch.ones(4, 63, dtype=torch.float64)
    last["_reset"] = torch.tensor([[True], [False], [False], [False]])
    out = env.reset(last)
    assert out["lqg_estimate"][0].abs().max() == 0 and out["lqg_estimate"][1:].eq(1).all()


def test_switch_on_zeroes_every_output_before_the_start():
    from torchrl.envs import StepCounter

    env = _env("E2", batch=2)
    policy = LQGPolicy(LinearModel.from_env(env))
    env = env.append_transform(policy.make_tensordict_primer()).append_transform(StepCounter())
    traj = env.rollout(10, SwitchOn(policy, 4))
    assert traj["action"][:, :4].abs().max() == 0 and traj["action"][:, 4:].abs().max() > 0
    assert traj["next", "lqg_estimate"][:, :4].abs().max() == 0


def test_lqg_reads_the_newest_frame_behind_a_history():
    from torchrl.envs import CatFrames, TransformedEnv

    plain = _env("E2", batch=2)
    policy = LQGPolicy(LinearModel.from_env(plain))
    stacked = TransformedEnv(_env("E2", batch=2), CatFrames(3, dim=-1, in_keys=["observation"],
                                                             out_keys=["observation"]))
    a = plain.append_transform(policy.make_tensordict_primer()).rollout(20, policy)["action"]
    b = stacked.append_transform(policy.make_tensordict_primer()).rollout(20, policy)["action"]
    assert torch.allclose(a, b)
