"""The student comparison puts mirrored pairs of a trajectory back in one orientation, and both students fit."""
import torch

from ks_torchrl.analysis.students import RecurrentStudent, WindowStudent, fit_and_score, trajectories
from ks_torchrl.plant.symmetry import reflect_actions, reflect_readings


def test_trajectories_undo_per_pair_mirroring(tmp_path):
    g = torch.Generator().manual_seed(0)
    starts, steps, frames = 3, 12, 8
    readings = torch.randn(starts, steps + frames - 1, 4, generator=g)
    obs = torch.stack([readings[:, k:k + frames].reshape(starts, -1) for k in range(steps)], 1)
    act = torch.randn(starts, steps, 4, generator=g)
    mirrored = torch.rand(starts, steps, generator=g) < 0.5
    mirrored[:, 0] = False
    stored_obs = torch.where(mirrored[..., None], reflect_readings(obs), obs)
    stored_act = torch.where(mirrored[..., None], reflect_actions(act), act)
    path = tmp_path / "labels.pt"
    torch.save({"observation": stored_obs.reshape(-1, 32), "action": stored_act.reshape(-1, 4),
                "distance": torch.zeros(starts * steps)}, path)
    data = trajectories(str(path), starts, steps)
    torch.testing.assert_close(data["observation"], obs)
    torch.testing.assert_close(data["action"], act)
    torch.testing.assert_close(data["reading"], obs[..., -4:])


def test_both_students_fit_a_law_of_the_readings():
    g = torch.Generator().manual_seed(1)
    readings = torch.randn(40, 20 + 7, 4, generator=g)
    obs = torch.stack([readings[:, k:k + 8].reshape(40, -1) for k in range(20)], 1)
    from tensordict import TensorDict
    data = TensorDict(observation=obs, reading=obs[..., -4:], action=0.4 * torch.tanh(obs[..., -4:] - obs[..., -8:-4]),
                      batch_size=[40, 20])
    for student in (WindowStudent(32), RecurrentStudent(hidden=16)):
        torch.manual_seed(0)
        score = fit_and_score(student, data[:30], data[30:], epochs=150, batch=10, lr=3e-3)
        assert score["test_r2"] > 0.8, (type(student).__name__, score)   # needs the last two readings
