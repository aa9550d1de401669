"""One agent per actuator: the ActuatorAgents transform and the local actor shared by every actuator."""
import pytest
import torch
from torchrl.envs import CatFrames, Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs

from ks_torchrl.agents.networks import LocalActorNet, make_local_actor
from ks_torchrl.envs import KuramotoSivashinskyEnv
from ks_torchrl.plant import FixedState
from ks_torchrl.solver import solutions
from ks_torchrl.transforms import ActuatorAgents, sensor_windows


def agents_env(n=8, L=44.0, N=128, window=2, frames=1, batch=3, target="E0", setpoint=False, **kw):
    base = KuramotoSivashinskyEnv(batch_size=[batch], L=L, N=N, target=target, n_actuators=n, n_sensors=n,
                                  local_distance=True, **kw)
    transforms = ([CatFrames(frames, dim=-1, in_keys=["observation"], out_keys=["observation"])] if frames > 1 else [])
    agents = ActuatorAgents.for_plant(base.plant, window, frames, setpoint=setpoint)
    env = TransformedEnv(base, Compose(*transforms, agents))
    env.set_seed(0)
    return env


@pytest.mark.parametrize("frames", [1, 3])
def test_specs_and_rollout_keys(frames):
    env = agents_env(frames=frames)
    check_env_specs(env)
    td = env.rollout(4)
    assert td["agents", "observation"].shape == (3, 4, 8, 2 * frames)
    assert td["next", "agents", "reward"].shape == (3, 4, 8, 1)
    assert td["next", "agents", "done"].shape == (3, 4, 8, 1)
    assert torch.equal(td["next", "agents", "done"], td["next", "done"].unsqueeze(-2).expand(3, 4, 8, 1))
    assert td["agents", "action"].shape == (3, 4, 8, 1) and "action" not in td.keys()


def test_windows_are_the_nearest_sensors_left_to_right():
    act = torch.tensor([2.5 * i for i in range(80)], dtype=torch.float64)
    assert sensor_windows(act, act, 200.0, 1)[:, 0].tolist() == list(range(80))   # its own sensor
    three = sensor_windows(act, act, 200.0, 3)
    assert three[0].tolist() == [79, 0, 1] and three[40].tolist() == [39, 40, 41]
    staggered = sensor_windows(act[:4] * 2.2, act[:4] * 2.2 + 2.75, 22.0, 4)
    assert staggered[0].tolist() == [2, 3, 0, 1]
    with pytest.raises(ValueError, match="window=9 must be an integer from 1 to the 8 sensors"):
        sensor_windows(act[:8], act[:8], 20.0, 9)


def test_observation_window_and_history_are_the_plants_readings():
    env = agents_env(frames=2, window=3)
    td = env.rollout(3)
    readings = td["next", "observation"].reshape(3, 3, 2, 8)   # CatFrames: frame by frame
    windows = sensor_windows(env.base_env.actuators.positions, env.base_env.sensors.positions, 44.0, 3)
    for agent in (0, 5):
        expected = readings[..., windows[agent]].reshape(3, 3, 6)
        assert torch.equal(td["next", "agents", "observation"][:, :, agent], expected)


def test_agent_rewards_partition_the_plants_distance_and_the_action_reaches_the_plant():
    start = FixedState(torch.from_numpy(solutions.load(44.0, 128)["E1"][0]))
    env = agents_env(batch=2, initial=start)
    base = KuramotoSivashinskyEnv(batch_size=[2], L=44.0, N=128, target="E0", n_actuators=8, n_sensors=8, initial=start)
    action = 0.5 * torch.rand(2, 8, 1, generator=torch.Generator().manual_seed(0)) - 0.25
    out = env.step(env.reset().set(("agents", "action"), action))["next"]
    ref = base.step(base.reset().set("action", action.squeeze(-1)))["next"]
    assert torch.allclose(out["distance"], ref["distance"])   # the same plant step
    local = -out["agents", "reward"].squeeze(-1)
    # equal cells (128 points, 8 actuators): the mean of the squared local distances is the squared distance
    assert torch.allclose(local.pow(2).mean(-1, keepdim=True), out["distance"].pow(2), rtol=1e-5)
    assert not torch.allclose(local, out["distance"].expand(2, 8))   # they are local: they differ by cell


def test_the_shared_actor_is_translation_equivariant_and_runs_at_another_count():
    """A shift of the state by one actuator spacing shifts every agent's window by one agent, and the
    shared actor's actions with it; the same weights run at another agent count."""
    torch.manual_seed(0)
    env = agents_env(n=8, L=44.0, N=128, window=3, batch=1)
    actor = make_local_actor(8, 3, hidden=[6], activations=["tanh"])
    v = torch.from_numpy(solutions.load(44.0, 128)["E2"][0]) + 0.3 * torch.sin(torch.arange(128) * 2 * torch.pi / 128)
    shifted = torch.roll(v, 16)   # one actuator spacing: 44 / 8 = 5.5 = 16 grid points
    actions = []
    for state in (v, shifted):
        env.base_env.initial = FixedState(state)
        actions.append(actor(env.reset())["agents", "action"][0, :, 0])
    assert torch.allclose(actions[1], torch.roll(actions[0], 1), atol=1e-6)
    assert not torch.allclose(actions[1], actions[0], atol=1e-3)   # the state was not symmetric
    net = actor.module
    wider = net.at(20)
    x = torch.randn(4, 20, 3)
    assert torch.allclose(wider(x)[:, :8], net(x[:, :8]))
    assert {k: v.shape for k, v in wider.state_dict().items()} == {k: v.shape for k, v in net.state_dict().items()}
    with pytest.raises(ValueError, match="expected input with shape\\[-2\\]=8"):
        net(x)


def test_a_local_actor_takes_one_activation():
    with pytest.raises(ValueError, match="one activation for its 2 hidden layers"):
        LocalActorNet(4, 2, hidden=[8, 8], activations=["swish", "tanh"])


def test_the_setpoint_is_the_targets_readings_in_each_window_and_keeps_the_equivariance_of_the_target():
    """With ``setpoint`` each agent reads the tiled E2's readings in its window after its own: they
    differ from agent to agent, repeat with the target's period, and a shift of the state by one
    period of the target (4 actuators) shifts the shared actor's actions by 4 agents."""
    from ks_torchrl.agents.networks import AgentsPolicy

    torch.manual_seed(0)
    env = agents_env(n=8, L=44.0, N=128, window=3, frames=2, batch=1, target="E2", setpoint=True,
                     sensor_placement="staggered")
    check_env_specs(env)
    agents, base = env.transform[-1], env.base_env
    target_readings = base.plant.observe(base.plant.target.unsqueeze(0))[0].float()
    td = env.reset()
    obs = td["agents", "observation"][0]   # (8 agents, 2 frames * 3 + 3)
    assert obs.shape == (8, 9)
    assert torch.allclose(obs[:, 6:], target_readings[agents.windows])
    assert not torch.allclose(obs[0, 6:], obs[1, 6:])   # E2 is not uniform: the agents' setpoints differ
    assert torch.allclose(obs[0, 6:], obs[4, 6:])       # ... and repeat with its period (22 = 4 actuators)
    actor = make_local_actor(8, 9, hidden=[6], activations=["tanh"])
    v = base.plant.target + 0.3 * torch.sin(torch.arange(128) * 2 * torch.pi / 128).to(base.plant.target)
    actions = []
    for state in (v, torch.roll(v, 64)):   # one period of the tiled target: 22 units, 64 points
        base.initial = FixedState(state)
        td = actor(env.reset())
        actions.append(td["agents", "action"][0, :, 0])
        policy = AgentsPolicy.of(agents, actor.module)   # the closed loop's policy: the same actions
        assert torch.allclose(policy(td["observation"]), td["agents", "action"].squeeze(-1))
    assert torch.allclose(actions[1], torch.roll(actions[0], 4), atol=1e-6)
    with pytest.raises(ValueError, match="setpoint must be the target's 8 readings, got shape \\(3,\\)"):
        ActuatorAgents(agents.windows, 8, 0.5, setpoint=torch.zeros(3))
