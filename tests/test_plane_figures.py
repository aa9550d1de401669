"""The evaluation's flow figures in a box: the dissipation ratio and the actuators' power."""
import torch

from ks_torchrl.analysis.experiments import make_controller
from ks_torchrl.cli.evaluate import eval_text
from ks_torchrl.envs.kolmogorov import KolmogorovEnv, kolmogorov_solver, laminar_state
from ks_torchrl.pipeline.config import load_config
from ks_torchrl.pipeline.evaluate import evaluate_policy, source_power
from ks_torchrl.plant.initial import FixedState, StateList

torch.set_num_threads(1)
SMALL = dict(grid=(32, 32), actuator_lattice=(4, 4), sensor_lattice=(4, 4))


def _cfg():
    return load_config("smoke_kolmogorov", ["network.actor=dense"])   # the controllers' dense interface


def _turbulent(n=2):
    """Turbulent states of the 32 x 32 box: the laminar flow plus smooth noise, 60 time units on."""
    solver = kolmogorov_solver(grid=(32, 32))
    g = solver.grid
    noise = torch.randn(n, 32, 32, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    w = solver.advance(solver.pde.laminar(g) + g.ifft(g.fft(noise) * (g.wavenumber_norm <= 4)), 6000)
    return w.reshape(n, -1)


def test_the_laminar_state_uncontrolled_dissipates_as_laminar_and_takes_no_power():
    zero = make_controller("none", _cfg())
    r = evaluate_policy(_cfg(), zero, n=2, t_end=2.0, initial=FixedState(laminar_state(grid=(32, 32)).reshape(-1)))
    assert abs(r["dissipation_ratio"] - 1) < 1e-7 and r["actuation_power"] == 0.0
    assert "D/D_lam 1.000, actuation power 0" in eval_text(r)


def test_a_turbulent_flow_dissipates_a_tenth_of_the_laminar_and_the_law_puts_power_in():
    starts = StateList(_turbulent())
    cfg = _cfg()
    free = evaluate_policy(cfg, make_controller("none", cfg), n=2, t_end=5.0, initial=starts)
    assert 0.03 < free["dissipation_ratio"] < 0.3 and free["actuation_power"] == 0.0
    law = evaluate_policy(cfg, make_controller("proportional", cfg, gain=2.0), n=2, t_end=5.0, initial=starts)
    assert law["actuation_power"] != 0.0 and law["dissipation_ratio"] < 0.5


def test_the_power_of_a_source_is_the_rate_of_change_of_the_energy():
    """The forcing's own power is the solver's ``input_power``; and with the actuators on, the energy
    changes at I + P - D over a control interval (trapezoid rule: to a fraction of a percent)."""
    env = KolmogorovEnv(initial=FixedState(laminar_state(grid=(32, 32)).reshape(-1)), **SMALL)
    plant, pde, g = env.plant, env.plant.solver.pde, env.plant.solver.grid
    w = _turbulent().reshape(2, 32, 32)
    assert torch.allclose(source_power(g, w, pde.forcing(g)[None])[:, 0], pde.input_power(w, g), rtol=1e-10)
    a = 2.0 * torch.randn(2, plant.n_actuators, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    shapes = plant.actuators.shapes.to(torch.float64)

    def rate(v):
        return (pde.input_power(v, g) + (source_power(g, v, shapes) * a).sum(-1) - pde.dissipation(v, g))

    after = plant.step(w, a)
    measured = (pde.energy(after, g) - pde.energy(w, g)) / plant.control_dt
    predicted = 0.5 * (rate(w) + rate(after))
    power = (source_power(g, w, shapes) * a).sum(-1)
    assert power.abs().min() > 0.05 * predicted.abs().max()   # the actuators' share is not negligible
    assert torch.allclose(measured, predicted, rtol=5e-3, atol=1e-4), (measured, predicted)
