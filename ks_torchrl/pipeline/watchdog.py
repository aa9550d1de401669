"""A watchdog over a collector's workers: a dead or stuck worker, or a signal, ends the collection
within a second or two, whatever the collector is doing.

TorchRL's multi-process collector notices a dead worker only where it looks (``queue_out.get``
with a timeout, then ``_check_for_faulty_process``); a worker killed while the main process is
inside another blocking call (a pipe ``recv`` of a weight sync, a queue whose lock the dead
worker held) blocks the main thread for ever, and a stopped worker (SIGSTOP, a frozen node)
blocks it in every case. A Python signal handler cannot break that wait: the interpreter retries
the interrupted system call (PEP 475), so SIGTERM only sets the run's flag and nobody reads it.

:class:`CollectorWatchdog` therefore runs each call into a worker collector (the next batch, a
weight sync) on one helper thread and waits for it on the calling thread, looking every
``poll_s`` seconds at

* the workers' process sentinels (``multiprocessing.connection.wait``, which does not reap them)
  for the ``process`` backend, and the liveness of the actors' processes for ``ray`` (their
  process ids asked once at the start; an actor on another node is watched by Ray's own errors
  and by the stall limit);
* the run's :class:`~ks_torchrl.pipeline.faults.StopRequest` (SIGTERM, SIGINT);
* the call's deadline: ``max(stall_floor_s, stall_factor x`` the median of the last batches' times
  ``)``, a stuck worker otherwise.

It raises :class:`~ks_torchrl.pipeline.faults.WorkerLost` (a death or a stall, one line naming the
worker) or :class:`CollectionStopped` (a signal), and the trainer's state is then that of the last
whole batch. :meth:`CollectorWatchdog.close` ends every worker however the run ends: TorchRL's own
``shutdown`` with a deadline on its own thread, then SIGKILL of whatever is left. This follows
PyTorch's ``DataLoader`` (a status-check interval on its queue, worker sentinels, a ``timeout`` for
a stuck worker, a watchdog in each worker for the parent's death:
:func:`ks_torchrl.agents.workers.watch_parent`) and
Lightning's checkpoint-then-exit on SIGTERM. Written here because TorchRL's collectors have no
such watchdog.
"""
from __future__ import annotations

import os
import signal
import statistics
import threading
import time
from collections import deque
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from multiprocessing import connection

from .faults import WorkerLost


class CollectionStopped(Exception):
    """A signal (SIGTERM, SIGINT) arrived while the run waited for its collector."""


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return f"{type(err).__name__}: {text.splitlines()[0]}" if text else type(err).__name__


class _Helper:
    """One daemon thread that runs the calls it is given, one at a time. A daemon, so that a call
    that never returns (a pipe to a stopped worker) does not hold up the interpreter's exit;
    ``concurrent.futures`` executors join their threads at exit, which would."""

    def __init__(self, name: str):
        self._calls: deque = deque()
        self._ready = threading.Condition()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, fn, *args) -> Future:
        future: Future = Future()
        with self._ready:
            self._calls.append((future, fn, args))
            self._ready.notify()
        return future

    def _run(self) -> None:
        while True:
            with self._ready:
                while not self._calls:
                    self._ready.wait()
                future, fn, args = self._calls.popleft()
            if not future.set_running_or_notify_cancel():
                continue
            try:
                future.set_result(fn(*args))
            except BaseException as err:   # handed to the waiting thread
                future.set_exception(err)


def _state(pid: int) -> str | None:
    """The state letter of ``/proc/<pid>/stat`` (R, S, T, Z, ...), ``None`` for no such process, ``"?"``
    where there is no ``/proc`` but the process exists."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return None
    except OSError:   # no /proc: existence only
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            pass
        return "?"


def _alive(pid: int) -> bool:
    """A process that exists and is not a zombie (a worker of another parent, e.g. a Ray actor)."""
    return _state(pid) not in (None, "Z", "X")


def _stopped(pid: int) -> bool:
    """A process stopped by a signal (SIGSTOP, SIGTSTP) or a tracer."""
    return _state(pid) in ("T", "t")


def _ray_worker_pids(collector) -> dict:
    """Process id of each of a Ray collector's actors that runs on this node (name -> pid)."""
    import ray

    actors = list(getattr(collector, "remote_collectors", None) or getattr(collector, "_remote_collectors", ()))
    if not actors:
        return {}
    here = ray.util.get_node_ip_address()
    try:
        where = ray.get([a.__ray_call__.remote(lambda self: (os.getpid(), ray.util.get_node_ip_address()))
                         for a in actors], timeout=60)
    except Exception:   # an older Ray without __ray_call__: Ray's errors and the stall limit only
        return {}
    return {f"ray collector actor {i}": pid for i, (pid, ip) in enumerate(where) if ip == here}


class CollectorWatchdog:
    """Calls into a multi-worker collector, watched (see the module's docstring).

    Args:
        collector: TorchRL ``Collector`` on the ``process`` or ``ray`` backend.
        backend: ``"process"`` or ``"ray"``.
        stop: the run's :class:`~ks_torchrl.pipeline.faults.StopRequest`, or ``None``.
        stall_factor, stall_floor_s: a call that takes longer than ``max(stall_floor_s,
            stall_factor x median batch time)`` is a stuck worker.
        poll_s: how often the workers and the stop flag are looked at while a call is pending.

    Examples:
        >>> class Workers:   # a stand-in for a collector, without worker processes
        ...     procs = []
        ...     def __iter__(self):
        ...         yield "batch"
        >>> dog = CollectorWatchdog(Workers(), "process")
        >>> list(dog.batches())
        ['batch']
    """

    def __init__(self, collector, backend: str, stop=None, stall_factor: float = 20.0, stall_floor_s: float = 60.0,
                 poll_s: float = 0.2):
        self.collector, self.backend, self.stop = collector, backend, stop
        self.stall_factor, self.stall_floor_s, self.poll_s = float(stall_factor), float(stall_floor_s), float(poll_s)
        self.times: deque = deque(maxlen=50)    # seconds of the last batches
        self._helper = _Helper("ks_torchrl-collector")
        self._closed = False
        self._pids = _ray_worker_pids(collector) if backend == "ray" else {}

    # -- what is watched ---------------------------------------------------------------------------
    def describe(self) -> str:
        """The watched workers in words, for the run's log."""
        procs = self._procs()
        if procs:
            return f"collector workers: processes {', '.join(str(p.pid) for p in procs)}"
        if self._pids:
            return "collector workers: " + ", ".join(f"{name} (process {pid})" for name, pid in self._pids.items())
        return "collector workers: none watched by process (Ray's errors and the stall limit only)"

    def _procs(self) -> list:
        return list(getattr(self.collector, "procs", ()) or ())

    def dead_worker(self) -> str | None:
        """One line naming a worker that has ended, or ``None`` while all are alive."""
        procs = self._procs()
        ended = connection.wait([p.sentinel for p in procs], timeout=0) if procs else []
        for i, proc in enumerate(procs):
            if proc.sentinel in ended:
                return f"collector worker {i} (process {proc.pid}) died with exit code {proc.exitcode}"
        for name, pid in self._pids.items():
            if not _alive(pid):
                return f"{name} (process {pid}) died"
        return None

    def limit_s(self) -> float:
        """How long a call may take before its worker counts as stuck."""
        if not self.times:
            return self.stall_floor_s
        return max(self.stall_floor_s, self.stall_factor * statistics.median(self.times))

    # -- calls -------------------------------------------------------------------------------------
    def call(self, what: str, fn, *args, timed: bool = False):
        """``fn(*args)`` on the helper thread; returns its result once it has one, or raises
        :class:`WorkerLost` or :class:`CollectionStopped` (see the module's docstring)."""
        if self._closed:
            raise RuntimeError("the collector's watchdog is closed")
        dead = self.dead_worker()   # one that died while the trainer was busy elsewhere (an update, a validation)
        if dead:
            raise WorkerLost(f"{dead} before {what}")
        limit = self.limit_s()
        t0 = time.monotonic()
        future = self._helper.submit(fn, *args)
        while True:
            try:
                result = future.result(timeout=self.poll_s)
                break
            except FutureTimeout:
                pass
            except Exception as err:   # TorchRL's or Ray's own error for a dead worker
                dead = self.dead_worker()
                raise WorkerLost(dead or f"a collector worker died while {what} ({_first_line(err)})") from None
            if self.stop is not None and self.stop.requested:
                raise CollectionStopped(self.stop.name)
            dead = self.dead_worker()
            if dead:
                raise WorkerLost(f"{dead} while {what}")
            waited = time.monotonic() - t0
            if waited > limit:
                median = f"{statistics.median(self.times):.2g} s" if self.times else "none yet"
                raise WorkerLost(f"a collector worker is stuck: {what} took more than {waited:.0f} s (limit "
                                 f"max(collector.stall_floor_s={self.stall_floor_s:g}, collector.stall_factor="
                                 f"{self.stall_factor:g} x median batch time {median}))")
        if timed:
            self.times.append(time.monotonic() - t0)
        return result

    def batches(self, iterator=None):
        """The collector's batches (or those of ``iterator``, one already started over it), each
        fetched by :meth:`call`."""
        iterator = iter(self.collector) if iterator is None else iterator
        done = object()
        while True:
            batch = self.call("collecting a batch", next, iterator, done, timed=True)
            if batch is done:
                return
            yield batch

    def update_policy_weights_(self, *args) -> None:
        self.call("sending the policy weights", self.collector.update_policy_weights_, *args)

    # -- the end -------------------------------------------------------------------------------------
    def close(self, timeout_s: float = 10.0) -> None:
        """End every worker, however the run ends; never raises.

        With every worker alive and running: TorchRL's ``shutdown`` (it closes the pipes, then
        terminates and kills what is left) on its own thread, for at most ``timeout_s``. Then, or
        at once after a death or with a stopped worker, SIGKILL of every worker still alive (a
        stopped process ignores every other signal); after a death or a stop, ``shutdown`` then
        releases the collector's own resources (Ray's actors), on its own thread, for at most
        ``timeout_s``."""
        if self._closed:
            return
        self._closed = True
        procs = self._procs()
        graceful = self.dead_worker() is None and not any(
            _stopped(pid) for pid in [p.pid for p in procs] + list(self._pids.values()))
        if graceful:
            self._shutdown(timeout_s)
        for proc in procs:   # whatever the shutdown left (or all of them after a death or with a stopped one)
            if proc.exitcode is None:
                _kill(proc.pid)
                proc.join(5.0)
        for pid in self._pids.values():
            if _alive(pid):
                _kill(pid)
        if not graceful:
            self._shutdown(timeout_s)

    def _shutdown(self, timeout_s: float) -> bool:
        """TorchRL's ``shutdown`` on a daemon thread; whether it returned within ``timeout_s``."""
        done = threading.Event()
        options = {"timeout": timeout_s, "raise_on_error": False} if self.backend == "process" else {"timeout": timeout_s}

        def shutdown():
            try:
                self.collector.shutdown(**options)
            except Exception:   # a collector whose worker died may fail to shut down: nothing left to save
                pass
            done.set()

        threading.Thread(target=shutdown, name="ks_torchrl-collector-shutdown", daemon=True).start()
        return done.wait(timeout_s + 2.0)


def _kill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


__all__ = ["CollectionStopped", "CollectorWatchdog"]
