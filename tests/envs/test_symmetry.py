"""The reflection v(x) -> -v(-x): a symmetry of the forced KS plant, its actuators, sensors and targets."""
import torch

from ks_torchrl.solver import solutions
from ks_torchrl.plant.symmetry import reflect, reflect_actions, reflect_readings
from ks_torchrl.solver import GaussianActuators, PointSensors, ks_solver


def test_targets_are_reflection_invariant():
    sols = solutions.load()
    for name in ("E1", "E2", "E3"):
        v = torch.from_numpy(sols[name][0])
        assert float((reflect(v) - v).abs().max()) < 1e-10, name
    tw = torch.from_numpy(sols["TW1"][0])       # a traveling wave is not: the check can fail
    assert float((reflect(tw) - tw).abs().max()) > 0.1


def test_forced_dynamics_sensors_and_actuators_are_equivariant():
    solver = ks_solver()
    act, sen = GaussianActuators(solver.grid), PointSensors(solver.grid)
    gen = torch.Generator().manual_seed(0)
    v = 0.5 * torch.randn(3, 64, dtype=torch.float64, generator=gen)
    v = v - v.mean(-1, keepdim=True)
    a = 0.4 * (2 * torch.rand(3, 4, dtype=torch.float64, generator=gen) - 1)
    torch.testing.assert_close(act.forcing(reflect_actions(a)), reflect(act.forcing(a)), rtol=0, atol=1e-13)
    out = solver.advance(v, 40, act.forcing(a))
    mirrored = solver.advance(reflect(v), 40, act.forcing(reflect_actions(a)))
    torch.testing.assert_close(mirrored, reflect(out), rtol=0, atol=1e-12)
    torch.testing.assert_close(sen(reflect(v)), reflect_readings(sen(v)), rtol=0, atol=1e-12)
    history = torch.cat([sen(v), sen(out)], -1)   # an 8-value history: each frame reflected alike
    torch.testing.assert_close(reflect_readings(history), torch.cat([reflect_readings(sen(v)),
                                                                     reflect_readings(sen(out))], -1))
