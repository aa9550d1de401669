"""Where a stage's metrics and progress go: the run's logger (TorchRL's CSV, TensorBoard or wandb
logger), tqdm's bar on a terminal, and a progress line every ``logger.progress_every_s`` seconds
when stderr is not a terminal (a log file, a cluster job), where tqdm's bar is off.
"""
from __future__ import annotations

import sys
import time

from tqdm import tqdm

#: The metrics shown beside tqdm's bar.
BAR_KEYS = ("reward", "distance", "loss_critic", "loss_actor")


class Every:
    """Due each time a counter reaches the next multiple of ``every`` after ``start`` (never for ``every <= 0``).

    Examples:
        >>> due = Every(100, start=150)
        >>> [n for n in (160, 200, 210, 300, 420) if due(n)]
        [200, 300, 420]
    """

    def __init__(self, every: int, start: int = 0):
        self.every = every
        self.next = (start // every + 1) * every if every > 0 else None

    def __call__(self, now: int) -> bool:
        if self.next is None or now < self.next:
            return False
        self.next += self.every
        return True


class Progress:
    """A stage's metrics: ``log_every``-th calls of :meth:`step` go to the ``logger`` (step: the
    frames), every call moves the bar, and a line (frames, updates/s, the last validation) is
    logged every ``every_s`` seconds where the bar is off.

    Examples:
        >>> lines = []
        >>> with Progress(lines.append, None, total=100, every_s=1e-9, bar=False) as progress:
        ...     progress.step(50, 50, {"updates": 10})
        ...     progress.step(100, 50, {"updates": 20, "val/successes": 3, "val/final_distance": 0.05})
        >>> lines[-1].split(",")[0], lines[-1].rsplit(": ", 1)[1]
        ('frames 100/100 (100 %)', '3 successes, mean final distance 0.050')
    """

    def __init__(self, log, logger, total: int, initial: int = 0, every_s: float = 30.0, log_every: int = 1,
                 bar: bool | None = None, calls: int = 0):
        self.log, self.logger, self.total, self.log_every = log, logger, total, max(1, log_every)
        self.bar = tqdm(total=total, initial=initial, unit="frame", dynamic_ncols=True, file=sys.stderr,
                        disable=None if bar is None else not bar)
        self.every_s, self.lines = float(every_s), self.bar.disable and every_s > 0
        self.t0 = self.last = time.perf_counter()
        self.calls, self.updates0, self.validation = calls, None, None   # calls: those before a resume

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.bar.close()

    def scalars(self, metrics: dict, step: int) -> None:
        if self.logger is not None:
            for key, value in metrics.items():
                self.logger.log_scalar(key, value, step=step)

    def step(self, frames: int, new: int, metrics: dict) -> None:
        """The metrics after a batch of ``new`` frames, ``frames`` in all; ``metrics["updates"]`` counts the updates."""
        self.calls += 1
        if self.calls % self.log_every == 0:
            self.scalars(metrics, frames)
        self.bar.update(new)
        self.bar.set_postfix({k: f"{metrics[k]:.3g}" for k in BAR_KEYS if k in metrics})
        if "val/successes" in metrics:
            self.validation = (f"{metrics['val/successes']} successes, mean final distance "
                               f"{metrics['val/final_distance']:.3f}")
        updates = metrics.get("updates", 0)
        if not self.lines:
            return
        if self.updates0 is None:
            self.updates0 = updates
        now = time.perf_counter()
        if now - self.last < self.every_s and frames < self.total:
            return
        self.last = now
        rate = (updates - self.updates0) / max(now - self.t0, 1e-9)
        self.log(f"frames {frames}/{self.total} ({100 * frames / self.total:.0f} %), {updates} updates, "
                 f"{rate:.0f} updates/s, {now - self.t0:.0f} s; last validation: {self.validation or '-'}")


__all__ = ["Every", "Progress"]
