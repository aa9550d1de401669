"""The plant and its closed loop: the env's physics, with gradients when asked."""
import pytest
import torch

from ks_torchrl.envs import FixedState, KuramotoSivashinskyEnv, get_system
from ks_torchrl.plant import Plant, closed_loop, rms_distance


def _start():
    return get_system("ks").initial_bank(1, "sirk3").sample(2, torch.Generator().manual_seed(0))


def test_closed_loop_under_actions_is_the_envs_step():
    start = _start()
    env = KuramotoSivashinskyEnv(target="E2", batch_size=[2], initial=FixedState(start[0]),
                                 actuator_normalisation="variance", divergence_threshold=1e6)
    env.set_seed(0)
    td = env.reset()
    actions = 0.5 * torch.tanh(torch.randn(2, 6, 4, generator=torch.Generator().manual_seed(1)))
    states = [env.state]
    for k in range(6):
        td["action"] = actions[:, k].float()
        td = env.step(td)["next"]
        states.append(env.state)
    traj = closed_loop(env.plant, states[0], 6, actions=actions.float().double())
    torch.testing.assert_close(traj.states, torch.stack(states, 1), rtol=0, atol=1e-12)
    torch.testing.assert_close(traj.distances, rms_distance(traj.states, env.plant.target)[..., 0])
    torch.testing.assert_close(traj.observations[:, -1].float(), td["observation"])


def test_gradients_only_when_asked_and_they_reach_the_first_action():
    plant = KuramotoSivashinskyEnv(target="E2").plant
    actions = torch.zeros(2, 5, 4, dtype=torch.float64, requires_grad=True)
    assert not closed_loop(plant, _start(), 5, actions=actions).distances.requires_grad
    d = closed_loop(plant, _start(), 5, actions=actions, grad=True).distances
    d[:, -1].sum().backward()
    assert float(actions.grad[:, 0].abs().sum()) > 0   # through 5 control steps of the solver


def test_policy_gets_the_frame_history_oldest_first_padded_with_the_first_reading():
    plant = KuramotoSivashinskyEnv(target="E2").plant
    seen = []

    def policy(x):
        seen.append(x.clone())
        return torch.zeros(x.shape[0], 4)

    traj = closed_loop(plant, _start(), 3, policy=policy, frames=2)
    first = traj.observations[:, 0].float()
    torch.testing.assert_close(seen[0], torch.cat([first, first], -1))
    torch.testing.assert_close(seen[2], torch.cat([traj.observations[:, 1], traj.observations[:, 2]], -1).float())


def test_bad_input_is_named():
    plant = KuramotoSivashinskyEnv(target="E2").plant
    with pytest.raises(ValueError, match="exactly one of policy= and actions="):
        closed_loop(plant, _start(), 3)
    with pytest.raises(ValueError, match=r"state must have shape \(B, 64\)"):
        closed_loop(plant, torch.zeros(2, 63, dtype=torch.float64), 3, actions=torch.zeros(2, 3, 4))
    with pytest.raises(ValueError, match="actions must have shape"):
        closed_loop(plant, _start(), 3, actions=torch.zeros(2, 2, 4))
    with pytest.raises(ValueError, match="control_interval must be a positive integer"):
        Plant(plant.solver, plant.actuators, plant.sensors, plant.target, control_interval=0)
    with pytest.raises(ValueError, match="target must have 64 grid values"):
        Plant(plant.solver, plant.actuators, plant.sensors, torch.zeros(10))
