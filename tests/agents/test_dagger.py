"""DAgger: the rollouts follow the teacher/student mixture, the labels are the teacher's, the
regression learns them, and nothing non-finite is stored."""
import copy

import pytest
import torch

from ks_torchrl.agents.dagger import DAgger, r2_score
from ks_torchrl.envs import get_system, make_env
from ks_torchrl.pipeline.config import load_config
from ks_torchrl.plant import closed_loop

FRAMES = 2


@pytest.fixture(scope="module")
def plant():
    return make_env(load_config("E2_sensors"), batch=1, train=False).base_env.plant


def _starts(plant, n=4, amplitude=0.5, seed=0):
    g = torch.Generator().manual_seed(seed)
    return plant.target.expand(n, -1) + amplitude * torch.randn(n, plant.grid_size, generator=g, dtype=plant.dtype)


class LinearTeacher:
    """A full-state feedback a = clip(K (s(v) - s(v_T))) that an observation-history student can represent."""

    def __init__(self, plant, seed=1):
        self.plant = plant
        self.K = 0.3 * torch.randn(4, 4, generator=torch.Generator().manual_seed(seed), dtype=plant.dtype)
        self.resets = 0

    def reset(self):
        self.resets += 1

    def act(self, v):
        return ((self.plant.observe(v) - self.plant.observe(self.plant.target)) @ self.K.T).clamp(-0.5, 0.5)


def _student(seed=0):
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(4 * FRAMES, 64), torch.nn.Tanh(), torch.nn.Linear(64, 4))


@pytest.mark.parametrize("beta", [0.0, 1.0])
def test_rollout_follows_the_student_or_the_teacher_and_labels_with_the_teacher(plant, beta):
    teacher, student = LinearTeacher(plant), _student()
    dagger = DAgger(plant, student, teacher, frames=FRAMES, batch_size=16)
    v0 = _starts(plant)
    dagger.collect(v0, steps=6, beta=beta)
    assert teacher.resets == 1 and len(dagger.buffer) == 4 * 6
    with torch.no_grad():
        if beta == 1.0:   # the teacher's own trajectory
            states, v = [v0], v0
            for _ in range(6):
                v = plant.step(v, teacher.act(v))
                states.append(v)
            states = torch.stack(states[:-1], 1)
        else:             # the student's closed loop, as the env would run it
            ref = closed_loop(plant, v0, 6, policy=lambda o: student(o), frames=FRAMES)
            states = ref.states[:, :-1]
    stored = dagger.pairs()
    torch.testing.assert_close(stored["state"].reshape(4, 6, -1), states.float(), rtol=1e-5, atol=1e-5)
    labels = teacher.act(states.reshape(-1, plant.grid_size)).float()
    torch.testing.assert_close(stored["action"], labels, rtol=1e-5, atol=1e-6)
    if beta == 0.0:   # the inputs are the frame history of the student's loop, oldest first, padded
        readings = ref.observations.float()   # with the first reading (as CatFrames builds it in the env)
        padded = torch.cat([readings[:, :1].expand(-1, FRAMES - 1, -1), readings], 1)
        history = torch.stack([padded[:, k:k + FRAMES].reshape(4, -1) for k in range(6)], 1)
        torch.testing.assert_close(stored["observation"].reshape(4, 6, -1), history)


@pytest.mark.parametrize("broken", [False, True])
def test_aggregation_and_regression_learn_the_teacher(plant, broken, monkeypatch):
    teacher = LinearTeacher(plant)
    dagger = DAgger(plant, _student(), teacher, frames=FRAMES, batch_size=64, lr=3e-3)
    if broken:   # a loss that pushes the student away from the labels
        monkeypatch.setattr(DAgger, "loss", lambda self, b: -(self.policy(b["observation"]) - b["action"]).pow(2).mean())
    for r in range(3):
        stats = dagger.collect(_starts(plant, n=8, seed=r), steps=10, beta=1.0 if r == 0 else 0.5 ** r)
        dagger.fit(300)
    held_out = DAgger(plant, dagger.policy, teacher, frames=FRAMES)
    held_out.collect(_starts(plant, n=8, seed=99), steps=10, beta=0.0)
    score = held_out.r2()
    if broken:
        assert score < 0.5, score
    else:   # measured: R2 0.97-0.99 on states of the student's own loop from unseen starts
        assert score > 0.9, score
    assert stats["pairs"] == 80 and len(dagger.buffer) == 240


def test_non_finite_labels_never_enter_the_buffer(plant):
    def teacher(v):
        a = torch.zeros(v.shape[0], 4, dtype=v.dtype)
        a[0] = float("nan")   # the teacher's plan for the first start blew up
        return a
    dagger = DAgger(plant, _student(), teacher, frames=FRAMES)
    stats = dagger.collect(_starts(plant, n=3), steps=4, beta=0.0)
    stored = dagger.pairs()
    assert stats["pairs"] == len(dagger.buffer) == 2 * 4
    assert all(torch.isfinite(v).all() for v in stored.values(True, True))


def test_r2_score_and_bad_settings(plant):
    y = torch.randn(50, 4)
    assert r2_score(y, y) == pytest.approx(1.0)
    assert r2_score(y.mean(0).expand(50, -1), y) == pytest.approx(0.0, abs=1e-12)
    dagger = DAgger(plant, _student(), LinearTeacher(plant), frames=FRAMES)
    with pytest.raises(ValueError, match="beta=1.5"):
        dagger.collect(_starts(plant), steps=2, beta=1.5)
    with pytest.raises(RuntimeError, match="buffer is empty"):
        dagger.fit(1)
    with pytest.raises(ValueError, match="batch_size=0"):
        DAgger(plant, _student(), LinearTeacher(plant), batch_size=0)


@pytest.mark.parametrize("weight", [1.0, 0.0])
def test_the_state_head_learns_the_visited_states_only_from_its_loss(plant, weight):
    """The auxiliary head on the student's last hidden layer regresses the stored states'
    deviations from the target; with its weight at 0 it stays untrained (the loss is what trains it)."""
    from ks_torchrl.agents.networks import StateHead, make_actor_net
    torch.manual_seed(0)
    student = make_actor_net(4 * FRAMES, 4, hidden=(64, 64), activations=("tanh", "tanh"),
                             center=plant.observe(plant.target).float().repeat(FRAMES))
    head = StateHead(student, plant.grid_size)
    assert len(head.state_dict()) == 2   # its own linear map; the layers it reads are the student's
    dagger = DAgger(plant, student, LinearTeacher(plant), frames=FRAMES, batch_size=64, lr=3e-3,
                    state_head=head, state_weight=weight, state_center=plant.target)
    dagger.collect(_starts(plant, n=16, amplitude=0.3), steps=20, beta=1.0)
    assert dagger.pairs()["state"].shape == (16 * 20, plant.grid_size)
    dagger.fit(300)
    if weight > 0:
        assert dagger.state_r2() > 0.4, dagger.state_r2()   # measured: 0.58 (2 frames do not pin the state)
    else:
        assert dagger.state_r2() < 0.1, dagger.state_r2()   # measured: -1.5
    with pytest.raises(ValueError, match="state_head needs store_state=True"):
        DAgger(plant, student, LinearTeacher(plant), state_head=head, store_state=False)
    with pytest.raises(ValueError, match="a StateHead on the student policy"):
        DAgger(plant, copy.deepcopy(student), LinearTeacher(plant), state_head=head)


@pytest.mark.parametrize("centred", [True, False])
def test_the_state_head_shares_one_pass_with_the_action(plant, centred):
    """The regression runs the shared layers once for the action and the state: the action is the
    actor network's own to the last bit, the prediction the head's, and the loss the two-pass loss."""
    from ks_torchrl.agents.networks import StateHead, make_actor_net
    torch.manual_seed(0)
    center = plant.observe(plant.target).float().repeat(FRAMES) if centred else None
    student = make_actor_net(4 * FRAMES, 4, hidden=(32, 32), activations=("swish", "tanh"), center=center)
    head = StateHead(student, plant.grid_size)
    o = torch.randn(5, 3, 4 * FRAMES)
    action, state = head.with_action(o)
    assert torch.equal(action, student(o)) and torch.equal(state, head(o))
    assert action.shape == (5, 3, 4) and state.shape == (5, 3, plant.grid_size)
    dagger = DAgger(plant, student, LinearTeacher(plant), frames=FRAMES, state_head=head, state_weight=0.5,
                    state_center=plant.target)
    batch = {"observation": o[0], "action": torch.randn(3, 4), "state": torch.randn(3, plant.grid_size)}
    two_pass = ((student(o[0]) - batch["action"]).pow(2).sum(-1).mean()
                + 0.5 * (head(o[0]) - (batch["state"] - plant.target.float())).pow(2).mean())
    torch.testing.assert_close(dagger.loss(batch), two_pass)


def test_scores_read_every_kth_pair_up_to_the_cap_and_agree_with_all_pairs(plant):
    """The default rows of r2: all pairs while they fit, then every k-th one, at most score_pairs."""
    teacher = LinearTeacher(plant)
    dagger = DAgger(plant, _student(), teacher, frames=FRAMES, batch_size=16)
    dagger.collect(_starts(plant, n=8), steps=10, beta=0.5)
    every = dagger.pairs()
    assert len(dagger.scored()) == 80
    assert dagger.r2() == dagger.r2(every)
    dagger.score_pairs = 30
    rows = dagger.scored()
    assert len(rows) == 27   # stride 3: rows 0, 3, ..., 78
    torch.testing.assert_close(rows["action"], every["action"][::3])
    assert dagger.r2() == dagger.r2(rows) 
