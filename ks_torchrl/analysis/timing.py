"""The timed loop of ``ks-torchrl bench`` and of its peers' rows (no torch, no project imports)."""
from __future__ import annotations

import time


def best_rate(fn, units_per_call: float, min_time: float = 0.4, repeats: int = 3) -> float:
    """``units_per_call`` x calls / s of ``fn``: the best of ``repeats`` timed loops after a warm-up
    call, each loop grown (doubling) until it runs ``min_time / repeats`` seconds."""
    fn()  # warm-up
    calls = 1
    while True:  # grow the loop until it runs long enough to time
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        elapsed = time.perf_counter() - t0
        if elapsed >= min_time / repeats or calls > 1 << 20:
            break
        calls *= 2
    best = elapsed
    for _ in range(repeats - 1):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, time.perf_counter() - t0)
    return units_per_call * calls / best
