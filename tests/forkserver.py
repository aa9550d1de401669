"""``ks-torchrl`` commands in processes of their own, forked from a server that has already
imported torch, TorchRL and the package, instead of started afresh (a fresh one spends several
seconds of CPU on those imports before it runs a line of the command).

:class:`Popen` is :class:`subprocess.Popen` for a ``ks-torchrl`` command line
(``[sys.executable, "-m", "ks_torchrl.cli", ...]``, ``[sys.executable, "-m", "ks_torchrl", ...]``
or the ``ks-torchrl`` script beside ``sys.executable``): the command runs in a process of its
own, with its own pid, standard streams (pipes, files, ``DEVNULL``, ``STDOUT``), environment,
working folder, resource limits (``rlimits={resource.RLIMIT_FSIZE: (soft, hard)}``), signals and
exit status (``-N`` when a signal ends it), in a session of its own (as with
``start_new_session=True``, asked for or not: the suite knows it, and what it starts, by that
session). It runs the command's module as ``python -m`` does and ends as an interpreter does
(threads joined, ``atexit``, streams flushed).

What such a process shares with the server is what the server imported (:data:`PRELOAD`) and its
parent, the server, instead of the test's process. A command line of another form, or an
environment that differs from the server's in what an interpreter reads at its start
(:data:`STARTUP`), gets a fresh process (:class:`subprocess.Popen`), and so does every command
where ``KS_TORCHRL_FORKSERVER=off``. A test whose subject is the start of a fresh interpreter
(the warnings it prints) uses :class:`subprocess.Popen` itself.

One server serves each test process (each xdist worker), started on first use and ended by
:func:`close`; it is tagged ``<suite>:<worker>:forkserver`` (see ``conftest.py``), and the
processes forked from it carry that tag in ``/proc/<pid>/environ``, so the suite knows a process
it forked by the session it leads (:func:`sessions`).
"""
import importlib
import json
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

#: what the server imports once (a name that does not exist is passed over)
PRELOAD = ("torch", "tensordict", "tensordict.nn", "torchrl", "torchrl.envs", "torchrl.collectors",
           "torchrl.data", "torchrl.modules", "torchrl.objectives", "omegaconf", "scipy.optimize",
           "ks_torchrl", "ks_torchrl.envs", "ks_torchrl.agents.ddpg", "ks_torchrl.pipeline.config",
           "ks_torchrl.pipeline.evaluate", "ks_torchrl.pipeline.train", "ks_torchrl.analysis.optimal")
#: environment variables read when an interpreter or a library starts: a command whose environment
#: differs from the server's in one of them gets a fresh process
STARTUP = ("PYTHON", "OMP_", "MKL_", "OPENBLAS", "KMP_", "LD_", "CUDA", "TORCH", "MALLOC")
#: modules a command line may name (``-m``), with the module each runs: the server does not import
#: that one, as ``python -m`` runs it afresh
MODULES = {"ks_torchrl.cli": "ks_torchrl.cli", "ks_torchrl": "ks_torchrl.__main__"}
TAG = "KS_TORCHRL_TEST"
SWITCH = "KS_TORCHRL_FORKSERVER"
_HEADER = struct.Struct("!Q")
_STATUS = struct.Struct("!i")


# -- the server -----------------------------------------------------------------------------------
def _receive(conn) -> tuple:
    head, fds, _, _ = socket.recv_fds(conn, _HEADER.size, 3)
    size, data = _HEADER.unpack(head)[0], b""
    while len(data) < size:
        part = conn.recv(size - len(data))
        if not part:
            raise EOFError("the client went away mid-request")
        data += part
    return json.loads(data), fds


def serve(path: str):
    """Fork a process for each request on the socket ``path``; returns only in a forked process,
    its request and standard streams."""
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(path)
    listener.listen(16)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    waiting = {}   # pid -> the connection that hears its wait status
    # a fork copies only the forking thread: no Python thread may run in the server (the thread
    # pools of the BLAS libraries that numpy and scipy load stop and restart around a fork, as for
    # multiprocessing's fork start method)
    if threading.active_count() != 1:
        raise SystemExit(f"the fork server runs {threading.active_count()} Python threads after its imports; "
                         "it forks only with one")
    print("ready", flush=True)
    while True:
        readable, _, _ = select.select([listener, wake_r], [], [])
        if listener in readable:
            conn, _ = listener.accept()
            conn.settimeout(30)   # a client that connects and goes silent does not hold the server
            try:
                request, fds = _receive(conn)
            except (OSError, EOFError, ValueError):
                conn.close()
                continue
            sys.stdout.flush()
            sys.stderr.flush()
            pid = os.fork()
            if pid == 0:
                conn.settimeout(None)
                signal.set_wakeup_fd(-1)
                signal.signal(signal.SIGCHLD, signal.SIG_DFL)
                for other in (listener, conn, *waiting.values()):
                    other.close()
                os.close(wake_r)
                os.close(wake_w)
                return request, fds
            for fd in fds:
                os.close(fd)
            try:
                conn.sendall(_STATUS.pack(pid))
            except OSError:
                pass
            waiting[pid] = conn
        try:
            while os.read(wake_r, 512):
                pass
        except BlockingIOError:
            pass
        while waiting:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if pid == 0:
                break
            conn = waiting.pop(pid, None)
            if conn is not None:
                try:
                    conn.sendall(_STATUS.pack(status))
                except OSError:   # the test that started it is over
                    pass
                conn.close()


def become(request: dict, fds: list) -> None:
    """Make this forked process the command's: its session, streams, limits, folder, environment,
    arguments and random state, as a fresh interpreter would have them."""
    os.setsid()   # with start_new_session or not: the suite knows the process by its session
    for target, fd in enumerate(fds):
        os.dup2(fd, target)
    for fd in set(fds):
        if fd > 2:
            os.close(fd)
    for res, soft, hard in request["rlimits"]:
        import resource

        resource.setrlimit(res, (soft, hard))
    os.chdir(request["cwd"])
    os.environ.clear()
    os.environ.update(request["env"])
    sys.argv = list(request["argv"])
    kind, target = request["run"]
    sys.path[0] = os.getcwd() if kind == "module" else str(Path(target).resolve().parent)
    import random

    random.seed()
    if "numpy" in sys.modules:
        sys.modules["numpy"].random.seed()


def main(path: str) -> None:
    for name in PRELOAD:
        try:
            importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name is None or not name.startswith(exc.name):
                raise
    early = [name for name in MODULES.values() if name in sys.modules]
    if early:
        raise SystemExit(f"the fork server's imports import {early}, which a command runs as __main__")
    request, fds = serve(path)
    become(request, fds)
    kind, target = request["run"]
    import runpy

    if kind == "module":
        runpy.run_module(target, run_name="__main__", alter_sys=True)
    else:
        runpy.run_path(target, run_name="__main__")


# -- the client -----------------------------------------------------------------------------------
class _Server:
    """This process's server: started on first use, ended by :func:`close`."""

    proc = None
    folder = None
    env = None
    lock = threading.Lock()

    @classmethod
    def address(cls) -> str:
        with cls.lock:
            if cls.proc is None or cls.proc.poll() is not None:
                cls.start()
            return os.path.join(cls.folder, "socket")

    @classmethod
    def start(cls) -> None:
        cls.folder = tempfile.mkdtemp(prefix="ks_forkserver_")
        env = dict(os.environ)
        suite = env.get(f"{TAG}_SUITE", "none")
        env[TAG] = f"{suite}:{os.environ.get('PYTEST_XDIST_WORKER', 'main')}:forkserver"
        cls.env = env
        with open(os.path.join(cls.folder, "log"), "w") as log:
            cls.proc = subprocess.Popen([sys.executable, __file__, os.path.join(cls.folder, "socket")], env=env,
                                        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=log,
                                        start_new_session=True, cwd=cls.folder)
        line = cls.proc.stdout.readline()
        if line.strip() != b"ready":
            cls.proc.wait(timeout=30)
            log = Path(cls.folder, "log").read_text()[-3000:]
            raise RuntimeError(f"the fork server did not start (exit code {cls.proc.returncode}):\n{log}")

    @classmethod
    def close(cls) -> None:
        with cls.lock:
            if cls.proc is not None:
                cls.proc.kill()
                cls.proc.wait()
                cls.proc.stdout.close()
                cls.proc = None
            if cls.folder is not None:
                for name in ("socket", "log"):
                    Path(cls.folder, name).unlink(missing_ok=True)
                os.rmdir(cls.folder)
                cls.folder = None


#: tag -> the pids of the processes forked for a test with that tag (each leads its session)
_LAUNCHED: dict = {}


def sessions(tag: str, prefix: bool = False) -> set:
    """The session ids of the processes forked for the test tagged ``tag`` (or, where ``prefix``,
    for each test whose tag starts with it)."""
    return {pid for t, pids in _LAUNCHED.items() if (t.startswith(tag) if prefix else t == tag) for pid in pids}


def close() -> None:
    """End this process's server (the processes forked from it are the tests' to end)."""
    _Server.close()


def _run_target(args) -> tuple | None:
    """``("module", name)`` or ``("path", script)`` for a ``ks-torchrl`` command line, else None."""
    args = [os.fspath(a) for a in args]
    if len(args) >= 3 and args[0] == sys.executable and args[1] == "-m" and args[2] in MODULES:
        return ("module", args[2]), args[2:]   # runpy sets argv[0] to the module's file, as -m does
    script = Path(sys.executable).with_name("ks-torchrl")
    if args and args[0] == str(script):
        return ("path", args[0]), args
    return None


def _startup(env: dict) -> dict:
    return {k: v for k, v in env.items() if k.startswith(STARTUP)}


class Popen(subprocess.Popen):
    """:class:`subprocess.Popen` for a ``ks-torchrl`` command line, forked from the server (see the
    module's docstring); ``rlimits`` maps a ``resource.RLIMIT_*`` to the ``(soft, hard)`` it gets."""

    def __init__(self, args, *, rlimits=None, **kwargs):
        self._rlimits = [(int(k), int(s), int(h)) for k, (s, h) in (rlimits or {}).items()]
        self.pid = None
        super().__init__(args, **kwargs)

    def _execute_child(self, args, executable, preexec_fn, close_fds, pass_fds, cwd, env, startupinfo, creationflags,
                       shell, p2cread, p2cwrite, c2pread, c2pwrite, errread, errwrite, *rest):
        env = dict(os.environ if env is None else {os.fsdecode(k): os.fsdecode(v) for k, v in env.items()})
        target = _run_target(args) if not (shell or executable or preexec_fn or pass_fds) else None
        if target is not None and os.environ.get(SWITCH, "").lower() != "off":
            address = _Server.address()
            if _startup(env) == _startup(_Server.env):
                pipes = (p2cread, p2cwrite, c2pread, c2pwrite, errread, errwrite)
                return self._fork(address, target, env, cwd, pipes)
        self._fresh = True
        return super()._execute_child(args, executable, self._with_rlimits(preexec_fn), close_fds, pass_fds, cwd,
                                      env, startupinfo, creationflags, shell, p2cread, p2cwrite, c2pread,
                                      c2pwrite, errread, errwrite, *rest)

    def _with_rlimits(self, preexec_fn):
        if not self._rlimits:
            return preexec_fn
        limits = self._rlimits

        def apply():
            import resource

            for res, soft, hard in limits:
                resource.setrlimit(res, (soft, hard))
            if preexec_fn is not None:
                preexec_fn()
        return apply

    def _fork(self, address, target, env, cwd, pipes):
        p2cread, p2cwrite, c2pread, c2pwrite, errread, errwrite = pipes
        (kind, name), argv = target
        request = {"run": [kind, name], "argv": argv, "env": env,
                   "cwd": os.fspath(cwd) if cwd is not None else os.getcwd(), "rlimits": self._rlimits}
        data = json.dumps(request).encode()
        fds = [fd if fd != -1 else std for fd, std in ((p2cread, 0), (c2pwrite, 1), (errwrite, 2))]
        self._conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self._conn.connect(address)
            socket.send_fds(self._conn, [_HEADER.pack(len(data))], fds)
            self._conn.sendall(data)
            self.pid = _STATUS.unpack(self._recv_exactly(_STATUS.size))[0]
            self._child_created = True
            _LAUNCHED.setdefault(env.get(TAG, ""), []).append(self.pid)
        finally:
            self._close_pipe_fds(p2cread, p2cwrite, c2pread, c2pwrite, errread, errwrite)
        self._fresh = False

    def _recv_exactly(self, size: int) -> bytes:
        data = b""
        while len(data) < size:
            part = self._conn.recv(size - len(data))
            if not part:
                raise RuntimeError(f"the fork server ended before it told the status of process {self.pid}")
            data += part
        return data

    def _try_wait(self, wait_flags):
        if self._fresh:
            return super()._try_wait(wait_flags)
        if wait_flags & os.WNOHANG and not select.select([self._conn], [], [], 0)[0]:
            return 0, 0
        status = _STATUS.unpack(self._recv_exactly(_STATUS.size))[0]
        self._conn.close()
        return self.pid, status

    def _internal_poll(self, _deadstate=None, **kwargs):
        if getattr(self, "_fresh", True):
            return super()._internal_poll(_deadstate=_deadstate, **kwargs)
        if self.returncode is None and self._waitpid_lock.acquire(False):
            try:
                if self.returncode is None:
                    pid, status = self._try_wait(os.WNOHANG)
                    if pid == self.pid:
                        self._handle_exitstatus(status)
            except (OSError, RuntimeError):
                if _deadstate is not None:
                    self.returncode = _deadstate
            finally:
                self._waitpid_lock.release()
        return self.returncode


def run(args, *, timeout=None, capture_output=False, rlimits=None, **kwargs) -> subprocess.CompletedProcess:
    """:func:`subprocess.run` through :class:`Popen`."""
    if capture_output:
        kwargs["stdout"] = kwargs["stderr"] = subprocess.PIPE
    with Popen(args, rlimits=rlimits, **kwargs) as proc:
        try:
            out, err = proc.communicate(timeout=timeout)
        except BaseException:
            proc.kill()
            proc.wait()
            raise
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


if __name__ == "__main__":
    main(sys.argv[1])
