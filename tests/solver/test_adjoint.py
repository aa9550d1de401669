"""The hand-written adjoint of the stage plan: the gradient of what the forward computed."""
import pytest
import torch

from ks_torchrl.envs.burgers import burgers_solver
from ks_torchrl.plant import Plant, closed_loop
from ks_torchrl.solver import GaussianActuators, PointSensors, ks_solver


def _state(batch=3, seed=0, scale=0.8):
    v = scale * torch.randn(batch, 64, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    return v - v.mean(-1, keepdim=True)


def _grads(solver, v, g, n_steps=7):
    v = v.clone().requires_grad_()
    g = g.clone().requires_grad_()
    out = solver.advance(v, n_steps, g)
    weights = torch.linspace(-1, 1, out.numel(), dtype=out.dtype).reshape(out.shape)
    (out.sin() * weights).sum().backward()
    return out.detach(), v.grad, g.grad


@pytest.mark.parametrize("scheme", ["sirk3", "ars443", "etdrk4"])
def test_adjoint_equals_autograd_through_every_operation(scheme):
    v, g = _state(), 0.3 * _state(seed=1)
    ref = _grads(ks_solver(scheme=scheme, gradient="autograd"), v, g)
    out = _grads(ks_solver(scheme=scheme, gradient="adjoint"), v, g)
    for a, b in zip(out, ref):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


def test_adjoint_of_another_pde_and_a_broadcast_forcing():
    v, g = _state(scale=0.3), 0.2 * _state(batch=1, seed=2)[0]       # forcing (N,), shared by the batch
    ref = _grads(burgers_solver(gradient="autograd"), v, g)
    out = _grads(burgers_solver(gradient="adjoint"), v, g)
    assert out[2].shape == (64,)
    for a, b in zip(out, ref):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


def test_rollout_gradient_matches_central_differences():
    solver = ks_solver()
    plant = Plant(solver, GaussianActuators(solver.grid), PointSensors(solver.grid), target=torch.zeros(64, dtype=torch.float64))
    v0 = _state(batch=2)
    actions = 0.3 * torch.randn(2, 12, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(3))

    def loss(a, grad=False):
        return closed_loop(plant, v0, 12, actions=a, grad=grad).distances[:, 1:].log().mean()

    a = actions.clone().requires_grad_()
    loss(a, grad=True).backward()
    direction = torch.randn(actions.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(4))
    eps = 1e-6
    fd = (loss(actions + eps * direction) - loss(actions - eps * direction)) / (2 * eps)
    assert float(fd) != 0.0
    torch.testing.assert_close((a.grad * direction).sum(), fd, rtol=1e-6, atol=1e-9)


def test_the_differentiated_loop_computes_the_same_states():
    env_solver = ks_solver()
    plant = Plant(env_solver, GaussianActuators(env_solver.grid), PointSensors(env_solver.grid),
                  target=torch.zeros(64, dtype=torch.float64))
    v0 = _state(batch=2)
    net = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.Tanh(), torch.nn.Linear(8, 4))
    plain = closed_loop(plant, v0, 20, policy=net)
    differentiated = closed_loop(plant, v0, 20, policy=net, grad=True)
    torch.testing.assert_close(differentiated.states.detach(), plain.states, rtol=0, atol=1e-12)
    differentiated.distances.mean().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())


def test_the_policy_loop_gradient_equals_autograd():
    grads = []
    for gradient in ("autograd", "adjoint"):
        solver = ks_solver(gradient=gradient)
        plant = Plant(solver, GaussianActuators(solver.grid), PointSensors(solver.grid),
                      target=torch.zeros(64, dtype=torch.float64))
        torch.manual_seed(5)   # the same weights for both
        net = torch.nn.Sequential(torch.nn.Linear(8, 8), torch.nn.Tanh(), torch.nn.Linear(8, 4)).double()
        policy = lambda x, net=net: net(x.double())   # noqa: E731
        closed_loop(plant, _state(batch=2), 10, policy=policy, frames=2, grad=True).distances.log().mean().backward()
        grads.append(torch.cat([p.grad.reshape(-1) for p in net.parameters()]))
    assert float(grads[0].abs().max()) > 0
    torch.testing.assert_close(grads[1], grads[0], rtol=1e-8, atol=1e-12)


@pytest.mark.compiles
@pytest.mark.timeout(150)   # the first compilation on a fresh machine
def test_compiled_adjoint_equals_eager_and_never_recompiles_on_the_grad_mode():
    from torch._dynamo.utils import counters

    v, g = _state(batch=2), 0.3 * _state(batch=2, seed=1)
    ref = _grads(ks_solver(), v, g, n_steps=3)
    solver = ks_solver(backend="dense", compile=True, compile_steps=3, compile_gradient=True)
    out = _grads(solver, v, g, n_steps=3)
    for a, b in zip(out, ref):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    solver.advance(v, 3, g)                           # inference with grad mode on, then off
    with torch.no_grad():
        solver.advance(v, 3, g)
    frames = counters["frames"]["ok"]
    for _ in range(3):
        _grads(solver, v, g, n_steps=3)
        solver.advance(v, 3, g)
        with torch.no_grad():
            solver.advance(v, 3, g)
    assert counters["frames"]["ok"] == frames          # nothing compiled again


def test_torch_func_transforms_still_differentiate_the_solver():
    solver, v = ks_solver(), _state(batch=1)[0]
    jac = torch.func.jacrev(lambda x: solver.advance(x, 3))(v)
    tangent = torch.randn(64, dtype=torch.float64, generator=torch.Generator().manual_seed(7))
    _, jvp = torch.func.jvp(lambda x: solver.advance(x, 3), (v,), (tangent,))
    assert jac.shape == (64, 64)
    torch.testing.assert_close(jac @ tangent, jvp, rtol=1e-9, atol=1e-12)


def test_second_derivatives_are_refused_not_wrong_and_edge_calls_still_work():
    solver, v, g = ks_solver(), _state(batch=2).requires_grad_(), 0.3 * _state(batch=2, seed=1)
    with pytest.raises(RuntimeError, match="first derivatives only.*gradient='autograd'"):
        torch.autograd.grad(solver.advance(v, 3, g).sin().sum(), v, create_graph=True)
    one = _state(batch=1)[0].requires_grad_()          # one state under a batch of forcings
    ref = ks_solver(gradient="autograd").advance(one, 3, g)
    torch.testing.assert_close(solver.advance(one, 3, g), ref, rtol=0, atol=1e-12)
    assert torch.equal(solver.advance(v, 0), solver.advance(v.detach(), 0))
    empty = solver.advance_sequence(v, 5, torch.zeros(2, 0, 64, dtype=torch.float64))
    assert empty.shape == (2, 1, 64)


def test_bad_options_and_shapes_are_named():
    with pytest.raises(ValueError, match="unknown gradient 'forward'"):
        ks_solver(gradient="forward")
    with pytest.raises(ValueError, match=r"forcings must have shape \(2, K, 64\)"):
        ks_solver().advance_sequence(_state(batch=2), 5, torch.zeros(2, 64, dtype=torch.float64))


def test_the_gradient_path_switches_on_a_built_solver():
    solver, v, g = ks_solver(), _state(batch=2).requires_grad_(), 0.3 * _state(batch=2, seed=1)
    assert type(solver.advance(v, 3, g).grad_fn).__name__ == "DenseAdvanceBackward"
    solver.gradient = "autograd"
    assert type(solver.advance(v, 3, g).grad_fn).__name__ != "DenseAdvanceBackward"
    solver.gradient = "adjoint"
    eager = solver._runner()
    solver.compile_gradient = False                   # the same value keeps the sweeps built
    assert solver._runner() is eager and not eager.runner.compile
    solver.compile_gradient = True                    # a new one builds them again, compiled
    assert solver._runner() is not eager and solver._runner().runner.compile


@pytest.mark.compiles
@pytest.mark.timeout(150)   # the first compilation on a fresh machine
def test_compiled_rollout_in_chunks_equals_autograd():
    v0 = _state(batch=2)
    actions = 0.3 * torch.randn(2, 3, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(6))
    grads = []
    for options in ({"gradient": "autograd"}, {"compile_gradient": True}):
        solver = ks_solver(**options)
        plant = Plant(solver, GaussianActuators(solver.grid), PointSensors(solver.grid),
                      target=torch.zeros(64, dtype=torch.float64), control_interval=1)
        a = actions.clone().requires_grad_()
        traj = closed_loop(plant, v0, 3, actions=a, grad=True)   # 3 control steps: one chunk of 3
        traj.distances.log().mean().backward()
        grads.append((traj.states.detach(), a.grad))
    torch.testing.assert_close(grads[1][0], grads[0][0], rtol=0, atol=1e-12)
    torch.testing.assert_close(grads[1][1], grads[0][1], rtol=1e-10, atol=1e-12)
