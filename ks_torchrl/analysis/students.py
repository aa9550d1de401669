"""Which student can carry the teacher: the recipe's 8-frame sensor history (an MLP) against a
recurrent actor (TorchRL's ``GRUModule`` over the sensor readings, its hidden state carried along
the whole trajectory), fitted to the same DAgger labels and scored on held-out starts.

``python -m ks_torchrl.analysis.students <labels.pt> [--rounds-of 64x80] [--epochs 60]``

The labels of a distillation run (``labels.pt``) hold, round after round, ``starts x steps`` pairs
in trajectory order. Runs before the labels were read from the storage wrote each pair through
the replay buffer's reflection transform, so some pairs are mirrored; each trajectory is put back
in one orientation first (consecutive 8-frame histories share 7 frames, which says whether a
pair was mirrored relative to its predecessor; a mirrored trajectory is itself a trajectory of
the plant). The score is the :func:`~ks_torchrl.agents.dagger.r2_score` of the teacher's actions
on the held-out starts' pairs, in the same split for both students.

Written here because it is a measurement on this project's labels; the recurrent module is
TorchRL's.
"""
from __future__ import annotations

import argparse
import json

import torch
from tensordict import TensorDict
from torchrl.modules import GRUModule

from ..agents.dagger import r2_score
from ..plant.symmetry import reflect_actions, reflect_readings

N_SENSORS = 4


def trajectories(path: str, starts: int, steps: int) -> TensorDict:
    """``(n_trajectories, steps)`` TensorDict of ``observation`` (the frame history), ``reading``
    (the latest reading) and ``action`` (the teacher's), each trajectory in one orientation."""
    data = torch.load(path, map_location="cpu", weights_only=True)
    obs, act = data["observation"], data["action"]
    per_round = starts * steps
    if len(obs) % per_round:
        raise ValueError(f"{path}: {len(obs)} pairs are not whole rounds of {starts} x {steps}")
    obs, act = obs.reshape(-1, steps, obs.shape[-1]).clone(), act.reshape(-1, steps, act.shape[-1]).clone()
    for k in range(1, steps):   # orient pair k like pair k-1
        prev, cur = obs[:, k - 1, N_SENSORS:], obs[:, k, :-N_SENSORS]
        flipped = (reflect_readings(cur) - prev).abs().amax(-1) < (cur - prev).abs().amax(-1)
        obs[:, k] = torch.where(flipped[:, None], reflect_readings(obs[:, k]), obs[:, k])
        act[:, k] = torch.where(flipped[:, None], reflect_actions(act[:, k]), act[:, k])
    return TensorDict(observation=obs, reading=obs[..., -N_SENSORS:].clone(), action=act,
                      batch_size=obs.shape[:2])


class RecurrentStudent(torch.nn.Module):
    """GRU over the latest readings (TorchRL's ``GRUModule``, run on whole sequences), then a head to
    bounded actions."""

    def __init__(self, hidden: int = 64, bound: float = 0.5):
        super().__init__()
        self.gru = GRUModule(input_size=N_SENSORS, hidden_size=hidden, in_key="reading", out_key="features",
                             default_recurrent_mode=True)   # whole sequences in one call
        self.head = torch.nn.Sequential(torch.nn.Linear(hidden, 64), torch.nn.Tanh(), torch.nn.Linear(64, N_SENSORS))
        self.bound = bound

    def forward(self, td: TensorDict) -> torch.Tensor:
        td = td.select("reading").clone()
        td["is_init"] = torch.zeros(*td.batch_size, 1, dtype=torch.bool)
        td["is_init"][:, 0] = True
        return self.bound * torch.tanh(self.head(self.gru(td)["features"]))


class WindowStudent(torch.nn.Module):
    """The recipe's input: the 8-frame history, an MLP of the recipe's widths."""

    def __init__(self, n_in: int, bound: float = 0.5):
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(n_in, 128), torch.nn.SiLU(), torch.nn.Linear(128, 64),
                                       torch.nn.Tanh(), torch.nn.Linear(64, N_SENSORS))
        self.bound = bound

    def forward(self, td: TensorDict) -> torch.Tensor:
        return self.bound * torch.tanh(self.net(td["observation"]))


def fit_and_score(student, train: TensorDict, test: TensorDict, epochs: int, batch: int = 32, lr: float = 1e-3,
                  seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(student.parameters(), lr=lr)
    for _ in range(epochs):
        for idx in torch.randperm(len(train), generator=g).split(batch):
            chunk = train[idx]
            loss = (student(chunk) - chunk["action"]).pow(2).sum(-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        return {"train_r2": r2_score(student(train), train["action"]), "test_r2": r2_score(student(test), test["action"]),
                "parameters": sum(p.numel() for p in student.parameters())}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("labels")
    p.add_argument("--rounds-of", default="64x80", help="starts x steps of each round")
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--test-share", type=float, default=0.25)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    starts, steps = (int(x) for x in args.rounds_of.split("x"))
    torch.manual_seed(args.seed)
    data = trajectories(args.labels, starts, steps)
    order = torch.randperm(len(data), generator=torch.Generator().manual_seed(args.seed))
    n_test = max(1, int(args.test_share * len(data)))
    test, train = data[order[:n_test]], data[order[n_test:]]
    result = {"labels": args.labels, "trajectories": len(data), "test_trajectories": n_test, "epochs": args.epochs}
    result["window_8_frames"] = fit_and_score(WindowStudent(data["observation"].shape[-1]), train, test, args.epochs,
                                              seed=args.seed)
    result["gru"] = fit_and_score(RecurrentStudent(), train, test, args.epochs, seed=args.seed)
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
