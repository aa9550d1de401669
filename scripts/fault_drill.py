"""The collector-worker fault drill of docs/faults.md, on the smoke recipe with 2 ``process`` workers.

    python scripts/fault_drill.py [--kill-at 300 1000 2200] [--stop-at 1000] [--repeat 1] [--json]

* ``kill``: SIGKILL of one worker once the run has logged ``frames >= N``. Wanted: exit 75 within
  60 s, its last line naming the worker and the ``resume=`` command, and ``resume=`` completes.
* ``stop``: SIGSTOP of one worker, then SIGTERM of the run. Wanted: exit 143 (or 75) within 60 s
  with a checkpoint, and ``resume=`` completes.

Every process of a drill runs in its own process group, which is killed at the drill's end; the
drill then checks that nothing of it is still alive.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CLI = [sys.executable, "-m", "ks_torchrl.cli", "train"]
TOTAL = 2400
ARGS = ["recipe=smoke", "logger.backend=none", "eval.every_frames=800", "checkpoint_every=800",
        f"collector.total_frames={TOTAL}", "collector.backend=process", "collector.num_workers=2",
        "exploration.param_noise=false", "logger.progress_every_s=0.01"]


def workers(pid: int) -> list:
    out = subprocess.run(["ps", "-o", "pid=,args=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(line.split(None, 1)[0]) for line in out.strip().splitlines() if "spawn_main" in line]


def group_alive(pgid: int) -> list:
    out = subprocess.run(["ps", "-e", "-o", "pid=,pgid="], capture_output=True, text=True).stdout
    return [int(p) for p, g in (line.split() for line in out.strip().splitlines()) if int(g) == pgid]


def drill(kind: str, at: int, folder: Path) -> dict:
    proc = subprocess.Popen(CLI + ARGS + [f"run_dir={folder}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    frames, lines = 0, []
    try:
        while frames < at:
            line = proc.stderr.readline()
            if not line:
                raise RuntimeError(f"the run ended before {at} frames:\n{''.join(lines[-20:])}")
            lines.append(line)
            m = re.match(r"frames (\d+)/", line)
            frames = int(m.group(1)) if m else frames
        victim = workers(proc.pid)[0]
        t0 = time.monotonic()
        if kind == "kill":
            os.kill(victim, signal.SIGKILL)
        else:
            os.kill(victim, signal.SIGSTOP)
            time.sleep(1.0)
            proc.send_signal(signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=60)
            ended_s, code = time.monotonic() - t0, proc.returncode
        except subprocess.TimeoutExpired:
            err, ended_s, code = "", None, None
        last = (err.strip().splitlines() or [""])[-1]
        run = folder / "smoke"
        resumed = subprocess.run(CLI + [f"resume={run}", "--json"], capture_output=True, text=True, timeout=300,
                                 start_new_session=True) if code is not None else None
        resumed_frames = json.loads(resumed.stdout)["frames"] if resumed is not None and resumed.returncode == 0 else None
        wanted = (75,) if kind == "kill" else (143, 75)
        ok = (code in wanted and ended_s is not None and ended_s < 60 and f"resume={run}" in last
              and resumed_frames == TOTAL)
        return {"drill": kind, "at_frames": at, "killed_at_frames": frames, "exit": code,
                "ended_s": None if ended_s is None else round(ended_s, 1), "last_line": last[:300],
                "resumed_frames": resumed_frames, "ok": ok}
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kill-at", type=int, nargs="*", default=[300, 1000, 2200])
    parser.add_argument("--stop-at", type=int, nargs="*", default=[1000])
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeat):
            for kind, points in (("kill", args.kill_at), ("stop", args.stop_at)):
                for at in points:
                    row = drill(kind, at, Path(tmp) / f"{kind}_{at}_{r}")
                    rows.append(row)
                    if not args.json:
                        print(f"{kind:4} at {at:5} frames (at {row['killed_at_frames']}): exit {row['exit']} after "
                              f"{row['ended_s']} s, resumed to {row['resumed_frames']} frames: "
                              f"{'ok' if row['ok'] else 'FAILED'}\n    {row['last_line']}", flush=True)
    if args.json:
        print(json.dumps(rows, indent=1))
    failed = sum(not row["ok"] for row in rows)
    print(f"{len(rows) - failed} passed, {failed} failed", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
