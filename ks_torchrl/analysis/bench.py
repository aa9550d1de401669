"""Throughput measurements (``make bench``, ``ks-torchrl bench <suite> [--json]``): the suites by
name (:data:`SUITES`), their text tables and the machine they ran on.

Speed is measured here and reported, never asserted in tests. Each figure is the best of a
few repeats of a timed loop after a warm-up, so one-off start-up costs are excluded. The
measurements are :mod:`~ks_torchrl.analysis.bench_solver`'s (the solver, its gradient, the env),
:mod:`~ks_torchrl.analysis.bench_training`'s (the training stages, updates, collection) and
:mod:`~ks_torchrl.analysis.bench_2d`'s (the solver on Kolmogorov flow, beside exponax); their
names are importable from here too.
"""
from __future__ import annotations

import platform

import torch

from . import peers
from .bench_2d import KOLMOGOROV_BATCHES, KOLMOGOROV_DTYPES, KOLMOGOROV_SIZES, kolmogorov_rows, kolmogorov_suite
from .bench_solver import (GRADIENT_CONFIGS, GRIDS, SOLVER_CONFIGS, env_scaling, env_throughput, gradient_throughput, grid_rows,
                           numpy_sirk3_steps_per_s, peer_solver_rows, solver_throughput)
from .bench_training import (SIZE_LENGTHS, STAGE_PATHS, collector_scaling, plain_ddpg_updates_per_s, size_rows, stage_times,
                             train_throughput)


def table(rows: list[dict], columns) -> str:
    """Text table of ``rows``; ``columns`` is a list of ``(header, key, format)``."""
    widths = [max(len(h), 10) for h, _, _ in columns]
    lines = [" ".join(f"{h:>{w}}" for (h, _, _), w in zip(columns, widths))]
    for r in rows:
        lines.append(" ".join(f"{format(r[k], f):>{w}}" for (_, k, f), w in zip(columns, widths)))
    return "\n".join(lines)


def machine() -> dict:
    return {"machine": platform.machine(), "processor": platform.processor() or platform.machine(),
            "torch_threads": torch.get_num_threads(), "torch": torch.__version__,
            "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}


def format_solver(rows: list[dict]) -> str:
    return table(rows, [("device", "device", ""), ("dtype", "dtype", ""), ("backend", "backend", ""),
                        ("compile", "compile", ""), ("batch", "batch", "d"), ("steps/s", "steps_per_s", ".3e"),
                        ("numpy 1-traj", "baseline_steps_per_s", ".3e"),
                        ("ratio", "speedup_vs_numpy", ".1f")])


def format_grids(rows: list[dict]) -> str:
    return table([{**r, "peer": "-" if r["peer_steps_per_s"] is None else f"{r['peer_steps_per_s']:.3e}",
                   "vs": "-" if r["ratio"] is None else f"{r['ratio']:.2f}x"} for r in rows],
                 [("L", "L", ".0f"), ("N", "N", "d"), ("batch", "batch", "d"), ("steps/s", "steps_per_s", ".3e"),
                  ("exponax steps/s", "peer", ""), ("/ exponax", "vs", "")])


def format_2d(rows: list[dict]) -> str:
    """``bench 2d``'s table; a note below it where the peer's rows were skipped (exponax missing)."""
    text = table([{**r, "peer_rate": "-" if r["peer_steps_per_s"] is None else f"{r['peer_steps_per_s']:.3e}",
                   "vs": "-" if r["ratio"] is None else f"{r['ratio']:.2f}x"} for r in rows],
                 [("N", "N", "d"), ("batch", "batch", "d"), ("dtype", "dtype", ""), ("steps/s", "steps_per_s", ".3e"),
                  ("exponax steps/s", "peer_rate", ""), ("/ exponax", "vs", "")])
    if rows and all(r["peer"] is None for r in rows):
        why = "not asked for" if peers.available() else "exponax is not importable here (pip install .[peers])"
        text += f"\n(exponax's rows skipped: {why})"
    return text


def format_2d_suite(result: dict) -> str:
    """``bench 2d``: the solver beside exponax, the env's frames per second, one APG iteration."""
    env = table(result["env"], [("N", "N", "d"), ("batch", "batch", "d"), ("frames/s", "frames_per_s", ".1f"),
                                ("solver steps/s", "solver_steps_per_s", ".3e")])
    a = result["apg"]
    apg = (f"one APG iteration, N = {a['N']}, {a['batch']} starts over {a['horizon']:g} time units: "
           f"{a['iteration_s']:.2f} s (forward {a['forward_s']:.2f} s, backward {a['backward_s']:.2f} s), "
           f"peak resident memory {a['peak_rss_gb']:.2f} GB")
    return "\n\n".join([format_2d(result["solver"]), env, apg])


def format_gradient(rows: list[dict]) -> str:
    return table([{**r, "vs": "-" if r["fwd_bwd_vs_peer"] is None else f"{r['fwd_bwd_vs_peer']:.2f}x"} for r in rows],
                 [("mode", "mode", ""), ("backend", "backend", ""), ("batch", "batch", "d"),
                  ("fwd steps/s", "fwd_steps_per_s", ".3e"), ("fwd+bwd steps/s", "fwd_bwd_steps_per_s", ".3e"),
                  ("fwd+bwd / exponax", "vs", "")])


def format_env(rows: list[dict]) -> str:
    return table(rows, [("batch", "batch", "d"), ("state", "include_state", ""),
                        ("env frames/s", "env_frames_per_s", ".3e"), ("solver frames/s", "solver_frames_per_s", ".3e"),
                        ("env/solver time", "env_over_solver_time", ".2f")])


def format_train(rows: list[dict]) -> str:
    return table(rows, [("recipe", "recipe", ""), ("compile", "compile", ""), ("updates/s", "updates_per_s", ".1f"),
                        ("plain updates/s", "plain_updates_per_s", ".1f"),
                        ("torchrl/plain time", "torchrl_over_plain_time", ".2f"),
                        ("sample ms", "sample_ms", ".2f"), ("collect frames/s", "collect_frames_per_s", ".0f")])


def format_stages(rows: list[dict]) -> str:
    return table(rows, [("stage", "stage", ""), ("path", "path", ""), ("s/iteration", "seconds_per_iteration", ".3f"),
                        ("iterations", "iterations", "d"), ("stage s", "stage_s", ".0f")])


def format_size(rows: list[dict]) -> str:
    batches = sorted(int(k[len("frames_per_s_b"):]) for k in rows[0] if k.startswith("frames_per_s_b")) if rows else []
    return table(rows, [("L", "L", "g"), ("N", "N", "d"), ("actuators", "actuators", "d"),
                        *[(f"frames/s b{b}", f"frames_per_s_b{b}", ".3e") for b in batches],
                        *[(f"act-steps/s b{b}", f"actuator_steps_per_s_b{b}", ".3e") for b in batches[-1:]],
                        ("updates/s", "updates_per_s", ".1f"), ("bytes/row", "row_bytes", "d"),
                        ("replay GB", "replay_gb", ".2f")])


def scaling() -> dict:
    return {"env": env_scaling(), "collector": collector_scaling()}


def format_scaling(result: dict) -> str:
    env = table(result["env"], [("device", "device", ""), ("batch", "batch", "d"),
                                ("env frames/s", "env_frames_per_s", ".3e")])
    col = table(result["collector"], [("workers", "workers", "d"), ("collector", "collector", ""),
                                      ("plants", "plants", "d"), ("frames/s", "frames_per_s", ".0f"),
                                      ("speedup", "speedup", ".2f")])
    return env + "\n\n" + col


#: ``ks-torchrl bench <name>``: ``(measure, format)`` of each suite, in the order of ``bench all``.
SUITES = {"solver": (solver_throughput, format_solver), "gradient": (gradient_throughput, format_gradient),
          "env": (env_throughput, format_env), "train": (train_throughput, format_train),
          "scaling": (scaling, format_scaling), "stages": (stage_times, format_stages),
          "size": (size_rows, format_size), "grids": (grid_rows, format_grids), "2d": (kolmogorov_suite, format_2d_suite)}

__all__ = ["GRADIENT_CONFIGS", "GRIDS", "KOLMOGOROV_BATCHES", "KOLMOGOROV_DTYPES", "KOLMOGOROV_SIZES", "SIZE_LENGTHS", "SOLVER_CONFIGS", "STAGE_PATHS", "SUITES", "collector_scaling", "env_scaling",
           "env_throughput", "format_2d", "format_2d_suite", "format_env", "format_gradient", "format_grids", "grid_rows", "format_scaling", "kolmogorov_rows", "kolmogorov_suite", "format_solver", "format_stages",
           "format_size", "format_train", "gradient_throughput", "machine", "numpy_sirk3_steps_per_s", "peer_solver_rows",
           "plain_ddpg_updates_per_s", "scaling", "size_rows", "solver_throughput", "stage_times", "table", "train_throughput"]
