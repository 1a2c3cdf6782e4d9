#!/usr/bin/env python3
"""Profile the driver at rest: the stack as bringup starts it on the mock, nothing
commanded (the motors on, holding the pretension), sampled by py-spy.

    .venv/bin/python scripts/profile_driver.py [--seconds 20] [--out out/profile]

Prints each thread's CPU from ``/proc`` over the window (nothing attached meanwhile),
named by ``py-spy dump``; with ``--spy S`` py-spy then records S seconds of stacks
(``driver.txt``; its samples show where the threads wait, mostly: it does not tell a
thread in ``select`` from one computing); with
``--tick``, the control loop's own CPU per tick by part: the driver's core and the
simulated device stepped in lockstep on a pty (test/lockstep.py, no DDS), each part's
thread CPU time summed over 3000 ticks at rest.  On a shared machine run it under the
heavy-run lock: it is a measurement.
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _thread_cpu(pid: int) -> dict[int, tuple[float, float]]:
    """Each thread's (user, system) CPU seconds so far."""
    out = {}
    tick = os.sysconf("SC_CLK_TCK")
    for task in Path(f"/proc/{pid}/task").iterdir():
        with open(task / "stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        out[int(task.name)] = (int(fields[11]) / tick, int(fields[12]) / tick)
    return out


def _driver_pid(stack_pid: int, timeout: float = 30.0) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        children = subprocess.run(["pgrep", "-P", str(stack_pid), "-f", "driver_node"],
                                  capture_output=True, text=True).stdout.split()
        if children:
            return int(children[0])
        time.sleep(0.5)
    sys.exit("profile_driver: no driver_node process appeared")


def summarise(lines: list[str], names: dict[int, str], top: int = 25) -> str:
    """Where py-spy's samples fall: per thread, per function (self and inclusive)."""
    per_thread: collections.Counter[str] = collections.Counter()
    own: collections.Counter[str] = collections.Counter()
    inclusive: collections.Counter[str] = collections.Counter()
    total = 0
    for line in lines:
        stack, _, count = line.rpartition(" ")
        if not stack:
            continue
        n = int(count)
        frames = stack.split(";")
        m = re.match(r"thread \((0x[0-9a-f]+)\)", frames[0])
        thread = frames[0]
        if m:
            frames = frames[1:]
        tid = re.search(r"\(tid (\d+)\)|\b(\d+)\b", thread)
        label = thread
        if tid:
            t = int(next(g for g in tid.groups() if g))
            label = names.get(t, thread)
        per_thread[label] += n
        total += n
        funcs = [re.sub(r" \(.*?/(tendon_arm_ros|site-packages|lib/python3\.\d+)/", r" (\1/", f)
                 for f in frames]
        if funcs:
            own[funcs[-1]] += n
        for f in set(funcs):
            inclusive[f] += n
    out = [f"{total} samples", "", "| thread | share of samples |", "|---|---|"]
    out += [f"| {k} | {v / total:.1%} |" for k, v in per_thread.most_common()]
    out += ["", "| function (own samples) | share |", "|---|---|"]
    out += [f"| `{k}` | {v / total:.1%} |" for k, v in own.most_common(top)]
    out += ["", "| function (with what it calls) | share |", "|---|---|"]
    out += [f"| `{k}` | {v / total:.1%} |" for k, v in inclusive.most_common(top)]
    return "\n".join(out)


def tick_parts(seconds: float = 3.0) -> str:
    """The control loop's CPU per tick at rest, by part (lockstep: no DDS, no threads)."""
    import tempfile

    sys.path.insert(0, str(REPO / "test"))
    from lockstep import Lockstep

    with tempfile.TemporaryDirectory() as tmp:
        rig = Lockstep(Path(tmp))
        rig.core.set_enabled(True)
        rig.run(2.5)  # enabled, no command: the pretension held
        core, spent = rig.core, collections.Counter()

        def timed(owner, name: str) -> None:
            fn = getattr(owner, name)

            def wrapper(*a, **k):
                t = time.thread_time()
                try:
                    return fn(*a, **k)
                finally:
                    spent[f"{type(owner).__name__}.{name}"] += time.thread_time() - t
            setattr(owner, name, wrapper)
        for owner, name in ((core, "service"), (core, "_read"), (core.decoder, "feed"),
                            (core, "_tick"), (core.controller, "step"), (core, "_send"),
                            (core, "_check_stall"), (core, "_check_stuck_load_cells")):
            timed(owner, name)
        start = rig.ticks
        rig.run(seconds)
        ticks = rig.ticks - start
    rows = ["| part (thread CPU per tick) | us |", "|---|---|"]
    rows += [f"| `{k}` | {v / ticks * 1e6:.1f} |" for k, v in spent.items()]
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="sampling window (20)")
    ap.add_argument("--settle", type=float, default=8.0, help="wait after start-up (8)")
    ap.add_argument("--spy", type=float, default=0.0,
                    help="after the window, record py-spy stacks for this long (s)")
    ap.add_argument("--rate", type=int, default=250, help="py-spy samples per second")
    ap.add_argument("--out", type=Path, default=REPO / "out" / "profile")
    ap.add_argument("--tick", action="store_true", help="also the tick's parts (lockstep)")
    args = ap.parse_args(argv)
    spy = shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy")
    args.out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, ROS_DOMAIN_ID=str(100 + os.getpid() % 60),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    bringup = Path(sys.executable).parent / "bringup"
    stack = subprocess.Popen([str(bringup), "--log-dir", str(args.out / "logs")], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    try:
        pid = _driver_pid(stack.pid)
        time.sleep(args.settle)
        before = _thread_cpu(pid)
        t0 = time.monotonic()
        time.sleep(args.seconds)  # the CPU window: nothing attached to the process
        after, wall = _thread_cpu(pid), time.monotonic() - t0
        dump = subprocess.run([spy, "dump", "--pid", str(pid)], capture_output=True,
                              text=True).stdout
        names = {int(t): n for t, n in re.findall(r"Thread (\d+) \([^)]*\): \"([^\"]+)\"",
                                                    dump)}
        raw = args.out / "driver.txt"
        if args.spy:
            subprocess.run([spy, "record", "--nonblocking", "--threads", "--format", "raw",
                            "--rate", str(args.rate), "--duration", str(int(args.spy)),
                            "--output", str(raw), "--pid", str(pid)], check=True,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    finally:
        stack.terminate()
        try:
            stack.wait(20)
        except subprocess.TimeoutExpired:
            stack.kill()
    zero = (0.0, 0.0)
    split = {t: tuple((a - b) / wall for a, b in zip(after[t], before.get(t, zero), strict=True))
             for t in after}
    cpu = {t: sum(s) for t, s in split.items()}
    print(f"driver process CPU over {wall:.1f} s: {sum(cpu.values()):.1%} of one core "
          f"(user {sum(s[0] for s in split.values()):.1%}, "
          f"system {sum(s[1] for s in split.values()):.1%})")
    print("| thread | CPU (/proc) | user | system |\n|---|---|---|---|")
    for t, c in sorted(cpu.items(), key=lambda kv: -kv[1]):
        if c > 0.001:
            print(f"| {names.get(t, t)} | {c:.1%} | {split[t][0]:.1%} | {split[t][1]:.1%} |")
    if args.spy:
        print()
        print(summarise(raw.read_text().splitlines(), names, top=12))
    if args.tick:
        print()
        print(tick_parts())
    return 0


if __name__ == "__main__":
    sys.exit(main())
