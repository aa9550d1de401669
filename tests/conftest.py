"""Suite-wide settings, and the processes the suite starts.

Every test runs with ``KS_TORCHRL_TEST=<suite>:<worker>:<n>`` in its environment, so every process it
starts (a ``ks-torchrl`` subprocess, its collector workers, a Ray cluster) carries the tag in
``/proc/<pid>/environ``, whatever started it. The teardown of each test, passed or failed, kills
the process group of every process with the test's tag, and the session checks at its end that no
process with the suite's tag is alive (it fails the run and names them if one is).

The ``ks-torchrl`` processes of the fault, sweep and lock tests are forked from a server that has
the package imported (``forkserver.py``): such a process carries the server's tag, so the tests
know it, and all it forks, by the session it leads.
"""
import os
import signal
import tempfile
import time
import uuid
from pathlib import Path

import pytest

import forkserver

os.environ.setdefault("WANDB_MODE", "disabled")

# Under pytest-xdist (``make test`` runs one worker per core) each worker, and each process a test
# starts, uses one thread: torch's default of one thread per core in every worker oversubscribes
# the cores, and its parallel kernels then run several times slower than on one thread.
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    # Inductor compiles in this process: its pool of compile workers would start processes on cores
    # the other test worker is using
    os.environ.setdefault("TORCHINDUCTOR_COMPILE_THREADS", "1")
    import torch

    torch.set_num_threads(1)

TAG = "KS_TORCHRL_TEST"
SUITE = "KS_TORCHRL_TEST_SUITE"
#: multiprocessing's per-process helpers: one started during a test serves the test process for the
#: rest of its life (it ends when that process does), so it is not a process the test left behind
HELPERS = ("multiprocessing.resource_tracker", "multiprocessing.forkserver")


def tagged(tag: str, prefix: bool = False) -> list:
    """``(pid, pgid, command line)`` of every live process (but this one) tagged ``tag``, or with a tag
    that starts with ``tag`` where ``prefix``, and of every process in a session that a process
    forked for such a test leads (:func:`forkserver.sessions`)."""
    needle = f"{TAG}={tag}".encode()
    match = (lambda item: item.startswith(needle)) if prefix else (lambda item: item == needle)
    forked = forkserver.sessions(tag, prefix)
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
            ppid, session = int(fields[1]), int(fields[3])
            with open(f"/proc/{entry}/environ", "rb") as fh:
                env = fh.read()
            if not env or (session not in forked and not any(match(item) for item in env.split(b"\0"))):
                continue   # not the test's, or a zombie
            with open(f"/proc/{entry}/cmdline", "rb") as fh:
                cmd = fh.read().replace(b"\0", b" ").decode(errors="replace").strip()
            if ppid == os.getpid() and any(helper in cmd for helper in HELPERS):
                continue   # this test process's own multiprocessing helper, started on first use: not the test's
            found.append((int(entry), os.getpgid(int(entry)), cmd[:200]))
        except (OSError, ProcessLookupError):   # gone meanwhile, or a zombie
            continue
    return found


def kill_tagged(tag: str, prefix: bool = False, grace_s: float = 0.0) -> list:
    """SIGKILL the process groups (and the processes) of :func:`tagged`; what was found alive (after
    up to ``grace_s`` seconds for them to end by themselves)."""
    deadline = time.monotonic() + grace_s
    alive = tagged(tag, prefix)
    while alive and time.monotonic() < deadline:
        time.sleep(0.2)
        alive = tagged(tag, prefix)
    own = os.getpgid(0)
    for pid, pgid, _ in alive:
        try:
            if pgid != own:
                os.killpg(pgid, signal.SIGKILL)
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    return alive


def pytest_configure(config):
    if SUITE not in os.environ:   # the controller (or a run without xdist): xdist workers inherit both
        os.environ[SUITE] = uuid.uuid4().hex[:12]
        # the suite's processes share one bank cache (ks_torchrl.plant.initial), left out of the home folder
        if "KS_TORCHRL_CACHE" not in os.environ:
            config._ks_cache = tempfile.TemporaryDirectory(prefix="ks_torchrl_cache_")
            os.environ["KS_TORCHRL_CACHE"] = config._ks_cache.name


#: "<seconds> <test id>" lines: the slowest tests of a ``make test`` run (``--store-durations``
#: writes it); a test not named there counts as :data:`SHORT_S` seconds, :data:`MARKED_S` if it
#: has a timeout marker of its own (a whole run in a process of its own)
DURATIONS = Path(__file__).with_name("durations.txt")
SHORT_S, MARKED_S, STORED = 1.0, 20.0, 60


def pytest_addoption(parser):
    parser.addoption("--store-durations", action="store_true",
                     help=f"write the {STORED} slowest tests of this run to tests/{DURATIONS.name}")


def _expected(items) -> list:
    table = {}
    if DURATIONS.is_file():
        for line in DURATIONS.read_text().splitlines():
            if line.strip() and not line.startswith("#"):
                seconds, nodeid = line.split(None, 1)
                table[nodeid.strip()] = float(seconds)
    marked = lambda item: MARKED_S if item.get_closest_marker("timeout") else SHORT_S  # noqa: E731
    return [table.get(item.nodeid, marked(item)) for item in items]


def pytest_collection_modifyitems(config, items):
    """The order in which ``--dist worksteal`` gives each of W workers a block of 1/W of the
    tests: each block starts with its share of the long tests (dealt longest first, each to the
    block with the least expected time, :data:`DURATIONS`), then the others in collection order.
    A long test started last would hold one core while the other has finished."""
    workers = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    cost = dict(zip(map(id, items), _expected(items)))
    sizes, left = [], len(items)
    for k in range(workers):   # the block sizes of worksteal's first distribution
        sizes.append(left // (workers - k))
        left -= sizes[-1]
    longest = sorted((item for item in items if cost[id(item)] > SHORT_S), key=lambda item: -cost[id(item)])
    blocks, load = [[] for _ in sizes], [0.0] * workers
    for item in longest:
        free = [k for k in range(workers) if len(blocks[k]) < sizes[k]]
        k = min(free, key=lambda k: (load[k] - SHORT_S * len(blocks[k]), k))
        blocks[k].append(item)
        load[k] += cost[id(item)]
    rest = iter(item for item in items if cost[id(item)] <= SHORT_S)
    for k, block in enumerate(blocks):
        block.extend(next(rest) for _ in range(sizes[k] - len(block)))
    items[:] = [item for block in blocks for item in block]


_durations = {}


def pytest_runtest_logreport(report):
    if report.when == "call":
        _durations[report.nodeid] = report.duration


def _store_durations(config) -> None:
    slowest = sorted(_durations.items(), key=lambda kv: -kv[1])[:STORED]
    lines = [f"# the {STORED} slowest tests of a run (pytest --store-durations): the order of conftest.py's blocks"]
    DURATIONS.write_text("\n".join(lines + [f"{seconds:.1f} {nodeid}" for nodeid, seconds in slowest]) + "\n")


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    """A test that compiled a graph in this process (torch.compile's count of unique graphs grew)
    without the ``compiles`` marker fails: an eager test that compiles by a recipe's default
    (``compile``, ``env.compile_gradient``) costs the suite 10-40 s of Inductor for nothing."""
    import sys

    def graphs():
        dynamo = sys.modules.get("torch._dynamo.utils")
        return dynamo.counters["stats"]["unique_graphs"] if dynamo is not None else 0

    before = graphs()
    result = yield
    compiled = graphs() - before
    if compiled and item.get_closest_marker("compiles") is None:
        pytest.fail(f"{item.nodeid} compiled {compiled} graph(s) with torch.compile: mark it "
                    "@pytest.mark.compiles, or run it eager (compile=false, env.compile_gradient=false)")
    return result


_count = {"n": 0}


@pytest.fixture(autouse=True)
def process_tag(monkeypatch):
    """This test's tag (see the module's docstring); its processes are killed at its teardown."""
    _count["n"] += 1
    tag = f"{os.environ[SUITE]}:{os.environ.get('PYTEST_XDIST_WORKER', 'main')}:{_count['n']}"
    monkeypatch.setenv(TAG, tag)
    yield tag
    kill_tagged(tag)


@pytest.fixture
def survivors(process_tag):
    """``survivors()``: the live processes this test has started (see :func:`tagged`)."""
    return lambda: tagged(process_tag)


def pytest_sessionfinish(session, exitstatus):
    forkserver.close()
    if hasattr(session.config, "workerinput"):   # an xdist worker: the controller checks once for all
        return
    if session.config.getoption("store_durations"):
        _store_durations(session.config)
    left = kill_tagged(os.environ[SUITE] + ":", prefix=True, grace_s=5.0)
    if left:
        reporter = session.config.pluginmanager.get_plugin("terminalreporter")
        lines = [f"{len(left)} process(es) started by the suite were still alive at its end (now killed):"]
        lines += [f"  pid {pid} (group {pgid}): {cmd}" for pid, pgid, cmd in left]
        (reporter.write_line if reporter else print)("\n".join(lines))
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
    cache = getattr(session.config, "_ks_cache", None)
    if cache is not None:
        cache.cleanup()
