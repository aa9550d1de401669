"""What the collectors' worker processes run in themselves: a watch on the process that started
them, so that none outlives its run."""
from __future__ import annotations

import multiprocessing
import os
import threading
import time


def watch_parent(poll_s: float = 1.0) -> None:
    """In a collector worker process: exit as soon as the process that started it is gone (killed
    with SIGKILL, say), as the workers of PyTorch's ``DataLoader`` do, so that no worker outlives
    its run. Does nothing in a process without a ``multiprocessing`` parent (the training process,
    a Ray actor: Ray ends its own) or when already watching."""
    if multiprocessing.parent_process() is None or getattr(watch_parent, "watching", False):
        return
    watch_parent.watching = True
    ppid = os.getppid()

    def watch():
        while True:
            time.sleep(poll_s)
            if os.getppid() != ppid:   # re-parented: the parent died
                os._exit(1)

    threading.Thread(target=watch, name="ks_torchrl-parent-watch", daemon=True).start()


__all__ = ["watch_parent"]
