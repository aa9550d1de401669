"""The collector watchdog on its own, with real worker processes and a collector that never
returns (what a dead pipe or a stopped worker gives): death, stall and signal each end the wait
within a second or two, and close() ends every worker, a stopped one included."""
import multiprocessing
import os
import signal
import threading
import time

import pytest

from ks_torchrl.pipeline.faults import StopRequest, WorkerLost
from ks_torchrl.pipeline.watchdog import CollectionStopped, CollectorWatchdog


class Blocked:
    """A collector whose batches never come, over real worker processes."""

    def __init__(self, n=2):
        ctx = multiprocessing.get_context("fork")
        self.procs = [ctx.Process(target=time.sleep, args=(60,), daemon=True) for _ in range(n)]
        for p in self.procs:
            p.start()
        self.shutdowns = 0

    def __iter__(self):
        threading.Event().wait()   # never
        yield

    def update_policy_weights_(self, *args):
        pass

    def shutdown(self, **kwargs):
        self.shutdowns += 1


@pytest.fixture
def blocked():
    collector = Blocked()
    yield collector
    for p in collector.procs:
        if p.is_alive():
            os.kill(p.pid, signal.SIGKILL)
        p.join(5)


def test_a_dead_worker_ends_a_blocked_wait_and_is_named(blocked):
    dog = CollectorWatchdog(blocked, "process", stall_floor_s=60)
    victim = blocked.procs[1]
    threading.Timer(0.5, os.kill, (victim.pid, signal.SIGKILL)).start()
    t0 = time.monotonic()
    with pytest.raises(WorkerLost, match=f"collector worker 1 \\(process {victim.pid}\\) died with exit code -9 "
                                         "while collecting a batch"):
        next(dog.batches())
    assert time.monotonic() - t0 < 3
    dog.close()
    assert all(not p.is_alive() for p in blocked.procs)


def test_a_worker_dead_before_the_call_is_seen_at_once(blocked):
    dog = CollectorWatchdog(blocked, "process")
    os.kill(blocked.procs[0].pid, signal.SIGKILL)
    blocked.procs[0].join(5)
    with pytest.raises(WorkerLost, match="collector worker 0 .* before sending the policy weights"):
        dog.update_policy_weights_()


def test_a_stall_is_a_stuck_worker_after_the_limit(blocked):
    dog = CollectorWatchdog(blocked, "process", stall_floor_s=1.0, stall_factor=5.0)
    dog.times.extend([0.01] * 5)   # median batch 0.01 s: the floor decides
    assert dog.limit_s() == 1.0
    t0 = time.monotonic()
    with pytest.raises(WorkerLost, match="a collector worker is stuck: collecting a batch took more than 1 s"):
        next(dog.batches())
    assert 1.0 <= time.monotonic() - t0 < 3
    dog.times.extend([1.0] * 50)
    assert dog.limit_s() == 5.0   # the factor decides once batches are slow


def test_sigterm_ends_a_blocked_wait(blocked):
    dog = None
    with StopRequest() as stop:
        dog = CollectorWatchdog(blocked, "process", stop=stop, stall_floor_s=60)
        threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGTERM)).start()
        t0 = time.monotonic()
        with pytest.raises(CollectionStopped, match="SIGTERM"):
            next(dog.batches())
        assert time.monotonic() - t0 < 3
    dog.close()


def test_close_kills_a_stopped_worker_and_skips_the_graceful_shutdown(blocked):
    os.kill(blocked.procs[0].pid, signal.SIGSTOP)
    time.sleep(0.2)
    dog = CollectorWatchdog(blocked, "process")
    t0 = time.monotonic()
    dog.close()
    assert time.monotonic() - t0 < 6
    assert all(not p.is_alive() for p in blocked.procs)
    assert blocked.shutdowns == 1   # only the final one, for the collector's own resources


def test_close_shuts_down_healthy_workers_gracefully(blocked):
    dog = CollectorWatchdog(blocked, "process")
    dog.close()   # the stand-in's shutdown leaves its processes: close kills what is left
    assert blocked.shutdowns == 1 and all(not p.is_alive() for p in blocked.procs)
    dog.close()   # twice is harmless
    assert blocked.shutdowns == 1
