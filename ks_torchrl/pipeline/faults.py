"""What a long run meets on a shared machine or a cluster, each said in one line.

* Pre-emption and Ctrl-C (SIGTERM, SIGINT): :class:`StopRequest` turns the signal into a flag
  that the loops read at their next safe point (after a collector batch, an APG iteration or an
  optimiser iteration); the run writes its checkpoint there and raises :class:`Interrupted`,
  whose message is the ``resume=`` command; the command line exits with ``128 + signal``
  (143 for SIGTERM, 130 for SIGINT), the convention of shells and SLURM. A second SIGINT
  while the first is handled stops at once (``KeyboardInterrupt``).
* Two processes on one run folder: :class:`RunLock`, an exclusive ``flock`` on
  ``<run>/run.lock`` held for the process's lifetime. A second process refuses in one line
  naming the first one's process. The kernel drops the lock when its process dies, however it
  dies, so a lock file left by a killed run is taken over, and the log says so.
* A dead collector worker: :class:`WorkerLost`, raised with the worker's name and the last
  checkpoint.
* Memory: :func:`resident_memory_mb`, logged at the start and at each checkpoint.

The full disk is handled where files are written (:func:`ks_torchrl.pipeline.checkpoint.save_atomic`).
Written here because TorchRL's trainers have no pre-emption handling or run lock; the
conventions follow Lightning's (checkpoint on SIGTERM, then exit) and SLURM's (SIGTERM ahead of
the kill, requeue by resuming).
"""
from __future__ import annotations

import ctypes
import fcntl
import os
import resource
import signal
import socket
import threading
import time
from pathlib import Path

SIGNALS = (signal.SIGTERM, signal.SIGINT)


class Interrupted(Exception):
    """A run stopped by a signal after writing its checkpoint; the message says how to resume."""

    def __init__(self, signum: int, message: str):
        super().__init__(message)
        self.signum = int(signum)

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class RunFolderBusy(RuntimeError):
    """Another live process holds the run folder's lock."""


class WorkerLost(RuntimeError):
    """A collector worker died during a run."""


class StopRequest:
    """SIGTERM and SIGINT set :attr:`signum` instead of killing the process, while inside ``with``.

    Only the main thread can install signal handlers; elsewhere (a run started from a worker
    thread) the context does nothing and signals keep their usual effect.

    Examples:
        >>> import os, signal
        >>> with StopRequest() as stop:
        ...     os.kill(os.getpid(), signal.SIGTERM)
        ...     stop.name
        'SIGTERM'
    """

    def __init__(self):
        self.signum = None
        self._previous = {}

    def _handler(self, signum, frame):
        if self.signum == signal.SIGINT and signum == signal.SIGINT:
            raise KeyboardInterrupt   # the second Ctrl-C: stop now
        self.signum = signum

    def __enter__(self) -> "StopRequest":
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._handler) for s in SIGNALS}
        return self

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)   # None: a handler set from C
        self._previous = {}

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else ""


class RunLock:
    """An exclusive lock on a run folder for as long as this process holds it.

    ``flock`` on ``<run>/run.lock``: the file records the holder's process id, host and start
    time for the message a second process prints. The lock itself is the kernel's, so it goes
    with its process, whether the process exits, crashes or is killed with SIGKILL: a lock file
    left behind is stale by construction and the next process takes it over.
    """

    def __init__(self, folder):
        self.path = Path(folder) / "run.lock"
        self._fd = None
        self.took_over = None   # the holder recorded in a stale lock file that was taken over

    def acquire(self) -> "RunLock":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise RunFolderBusy(f"run folder {self.path.parent} is in use by {holder}; wait for it to end or "
                                "stop it before resuming") from None
        previous = os.pread(fd, 200, 0).decode(errors="replace").strip()
        self.took_over = previous or None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"process {os.getpid()} on {socket.gethostname()} since "
                      f"{time.strftime('%Y-%m-%d %H:%M:%S')}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            os.ftruncate(self._fd, 0)
            os.close(self._fd)   # closing drops the flock
            self._fd = None

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def lock_holder(folder) -> int | None:
    """The process id holding ``<folder>/run.lock``, if it is a live process on this host, else ``None``.

    Read from what :class:`RunLock` records, without taking the lock (taking it, even for a moment,
    could make a run starting at that moment refuse)."""
    try:
        text = (Path(folder) / "run.lock").read_text()
    except OSError:
        return None
    parts = text.split()
    if len(parts) < 4 or parts[0] != "process" or parts[3] != socket.gethostname() or not parts[1].isdigit():
        return None
    pid = int(parts[1])
    try:   # alive, and a ks_torchrl process (not another one that got the id of a killed run)
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            command = fh.read()
    except OSError:
        return None
    return pid if b"ks_torchrl" in command or b"ks-torchrl" in command else None


#: Environment variable: the process id of the parent that a ``ks-torchrl`` process must not
#: outlive (set by ``ks-torchrl sweep`` for the trainings it starts, see :func:`die_with_parent`).
PARENT_ENV = "KS_TORCHRL_PARENT_PID"


def die_with_parent() -> None:
    """With :data:`PARENT_ENV` set: this process gets SIGTERM when the thread that started it ends
    (Linux ``PR_SET_PDEATHSIG``), so that a training started by a sweep's trial stops with a
    checkpoint when its Ray worker is killed; if that parent is already gone, at once. (Ray's own
    clean-up of a dead worker's children, on by default, SIGKILLs them first: the sweep turns it
    off for the Ray it starts, and a cluster's nodes should be started with it off, see
    docs/training.md.)"""
    parent = os.environ.get(PARENT_ENV, "")
    if not parent.isdigit():
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0)   # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        return
    if os.getppid() != int(parent):
        os.kill(os.getpid(), signal.SIGTERM)


def resident_memory_mb() -> float:
    """This process's resident set size now, in MB (``VmRSS`` of ``/proc/self/status``; the peak
    from ``getrusage`` where there is no ``/proc``)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


__all__ = ["PARENT_ENV", "Interrupted", "RunFolderBusy", "RunLock", "StopRequest", "WorkerLost", "die_with_parent",
           "lock_holder", "resident_memory_mb"]
