"""DAgger with a recurrent student (SequenceDAgger): a stored trajectory is the student's own
closed loop, the memory over it is the env's (from zero at the start), nothing non-finite is
stored, the regression learns the teacher, and a state head trains the memory."""
import pytest
import torch

from ks_torchrl.agents.dagger import SequenceDAgger
from ks_torchrl.agents.networks import MemoryActor, RecurrentPolicy, StateHead
from ks_torchrl.plant import closed_loop
from test_dagger import _starts, plant  # noqa: F401  (the plant fixture and the starts of the feed-forward tests)

FRAMES = 2


def _student(plant, seed=0):
    torch.manual_seed(seed)
    return MemoryActor(4 * FRAMES, 4, memory_size=16, hidden=(32, 32),
                       center=plant.observe(plant.target).float().repeat(FRAMES))


def _teacher(plant, seed=1):
    """A full-state linear feedback on the readings, clipped."""
    K = 0.3 * torch.randn(4, 4, generator=torch.Generator().manual_seed(seed), dtype=plant.dtype)
    return lambda v: ((plant.observe(v) - plant.observe(plant.target)) @ K.T).clamp(-0.5, 0.5)


def test_a_stored_trajectory_is_the_students_closed_loop_and_its_memory_the_envs(plant):
    """With the student acting alone the stored windows are those of its closed loop as
    ``closed_loop`` (the env's history) runs it, and the head over the memory of the stored sequence
    gives the loop's own actions at every step: the memory starts from zero at each trajectory."""
    student = _student(plant)
    with torch.no_grad():   # a non-trivial memory: the GRU's weights away from their small initial values
        for p in student.gru.parameters():
            p.mul_(3.0)
    dagger = SequenceDAgger(plant, student, _teacher(plant), frames=FRAMES, batch_size=2)
    v0 = _starts(plant)
    stats = dagger.collect(v0, steps=6, beta=0.0)
    stored = dagger.pairs()
    assert len(dagger.buffer) == 4 and stored["observation"].shape == (4, 6, 4 * FRAMES)
    assert stats["pairs"] == dagger.labelled == 24 and bool(stored["mask"].all())
    with torch.no_grad():
        ref = closed_loop(plant, v0, 6, policy=RecurrentPolicy(student), frames=FRAMES,
                          memory=student.initial_memory(4))
        torch.testing.assert_close(stored["state"], ref.states[:, :-1].float(), rtol=1e-5, atol=1e-5)
        action, _ = dagger.outputs(dagger.features(stored["observation"]))
        torch.testing.assert_close(action, ref.actions.float(), rtol=1e-5, atol=1e-6)
        # the memory matters here: the head with the memory at rest gives other actions
        at_rest = student.head(torch.cat([torch.zeros(4, 6, 16), stored["observation"]], -1))
        assert (at_rest - action).abs().max() > 1e-3
        # a trajectory's memory is its own: a batch of one gives the same actions as the batch of four
        torch.testing.assert_close(dagger.outputs(dagger.features(stored["observation"][2:3]))[0], action[2:3])
    labels = dagger.label_pairs()
    assert labels.batch_size == (24,) and "mask" not in labels.keys()


def test_a_diverged_start_stops_being_labelled_and_nothing_non_finite_is_stored(plant):
    def teacher(v):
        a = torch.zeros(v.shape[0], 4, dtype=v.dtype)
        a[0] = float("nan")    # the first start's label blew up from its first step
        a[1, :] = 0.5 if v.shape[0] > 1 else 0.0
        return a
    dagger = SequenceDAgger(plant, _student(plant), teacher, frames=FRAMES, batch_size=2)
    v0 = _starts(plant, n=3)
    v0[1] = float("nan")        # the second start is not finite at all
    stats = dagger.collect(v0, steps=5, beta=0.0)
    assert len(dagger.buffer) == 1 and stats["pairs"] == dagger.labelled == 5   # the third start only
    assert all(torch.isfinite(v).all() for v in dagger.pairs().values(True, True))

    dagger = SequenceDAgger(plant, _student(plant), lambda v: torch.zeros(v.shape[0], 4, dtype=v.dtype),
                            frames=FRAMES, batch_size=2, divergence_threshold=0.5)
    far = _starts(plant, n=2, amplitude=0.0)
    far[1] += 1.0   # the second start is past the threshold (distance 1): never labelled; the first holds the target
    dagger.collect(far, steps=4, beta=1.0)
    assert len(dagger.buffer) == 1 and bool(dagger.pairs()["mask"].all())


@pytest.mark.parametrize("broken", [False, True])
def test_the_regression_along_trajectories_learns_the_teacher(plant, broken, monkeypatch):
    teacher = _teacher(plant)
    dagger = SequenceDAgger(plant, _student(plant), teacher, frames=FRAMES, batch_size=8, pairs_per_update=64, lr=3e-3)
    if broken:   # a loss that pushes the student away from the labels
        monkeypatch.setattr(SequenceDAgger, "loss",
                            lambda self, b: -(self.outputs(self.features(b["observation"]))[0]
                                              - b["action"]).pow(2).mean())
    for r in range(2):
        dagger.collect(_starts(plant, n=8, seed=r), steps=10, beta=1.0 if r == 0 else 0.5 ** r)
        dagger.fit(120)
    held_out = SequenceDAgger(plant, dagger.policy, teacher, frames=FRAMES)
    held_out.collect(_starts(plant, n=8, seed=99), steps=10, beta=0.0)
    score = held_out.r2()
    if broken:
        assert score < 0.5, score
    else:   # measured: R2 0.99 on the student's own loops from unseen starts (broken: -15.6)
        assert score > 0.85, score
    assert len(dagger.buffer) == 16 and dagger.labelled == 160


def test_the_state_head_reads_the_memory_and_is_trained_by_its_loss(plant):
    student = _student(plant)
    head = StateHead(student.head, plant.grid_size)
    dagger = SequenceDAgger(plant, student, _teacher(plant), frames=FRAMES, batch_size=8, pairs_per_update=128,
                            lr=3e-3, state_head=head, state_weight=1.0, state_center=plant.target)
    dagger.collect(_starts(plant, n=16, amplitude=0.3), steps=20, beta=1.0)
    before = dagger.state_r2()
    gru_before = [p.detach().clone() for p in student.gru.parameters()]
    dagger.fit(120)
    # measured: -0.50 before, 0.51 after (2 frames and 16 units of memory, 120 steps)
    assert dagger.state_r2() > max(0.3, before + 0.5), (before, dagger.state_r2())
    assert any(not torch.equal(a, b) for a, b in zip(gru_before, student.gru.parameters()))   # the memory learns
    with pytest.raises(ValueError, match="a StateHead on the student's head"):
        SequenceDAgger(plant, _student(plant), _teacher(plant), state_head=head)
    with pytest.raises(ValueError, match="must be a MemoryActor"):
        SequenceDAgger(plant, torch.nn.Linear(8, 4), _teacher(plant))
    with pytest.raises(ValueError, match="pairs_per_update=0"):
        SequenceDAgger(plant, student, _teacher(plant), pairs_per_update=0)
