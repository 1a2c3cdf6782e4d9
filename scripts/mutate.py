#!/usr/bin/env python3
"""Mutation run: break one rule minimally, run the tests that should notice.

    .venv/bin/python scripts/mutate.py                 # the named mutations (docs/testing.md)
    .venv/bin/python scripts/mutate.py --sweep         # plus operator mutations (AST sweep)
    .venv/bin/python scripts/mutate.py --list          # what would run
    .venv/bin/python scripts/mutate.py --only abort    # mutations whose name contains 'abort'

Heavy (it runs test files once per mutant): on a shared machine, start it where it does
not compete with other heavy runs (e.g. under ``flock`` on a lock file of your choice).
Each mutant runs in a temporary copy of the repository (its own ``PYTHONPATH``, so the
installed package is not what is tested), so ``--jobs`` mutants run side by side
safely.  A mutant is *caught* when its tests fail, *survived* when they
pass, *stale* when its snippet is no longer in the source (the list needs updating: a
stale row is reported as an error, never as caught).  Exit status 1 if any named
mutation survived or is stale.
"""

from __future__ import annotations

import argparse
import ast
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PKG = "tendon_arm_ros"
IGNORE = shutil.ignore_patterns(".venv", ".git", "out", "build", "install", "log",
                                "__pycache__", "*.egg-info", ".pytest_cache", ".ruff_cache",
                                ".hypothesis")


@dataclass(frozen=True)
class Mutation:
    name: str
    path: str  # relative to the repository
    old: str  # exact source text, must occur ``occurrence``-th (0-based) in the file
    new: str
    tests: tuple[str, ...]  # pytest arguments (files or node ids)
    occurrence: int = 0

    def apply(self, text: str) -> str | None:
        start = -1
        for _ in range(self.occurrence + 1):
            start = text.find(self.old, start + 1)
            if start < 0:
                return None
        return text[:start] + self.new + text[start + len(self.old):]


M = "tendon_arm_ros/model/"
H = "tendon_arm_ros/hardware/"
KIN_TESTS = ("test/test_model_kinematics.py",)
D = "tendon_arm_ros/diagnosis/doctor/rules.py"
DOCTOR_TESTS = ("test/test_doctor_gates.py",)

# The issue 15 table first (re-checked on every run), then what the new tests pin down.
NAMED: tuple[Mutation, ...] = (
    Mutation("coupling rotation sign flipped, single path", M + "kinematics.py",
             "dx, dy = c * bx + sn * by, c * by - sn * bx",
             "dx, dy = c * bx - sn * by, c * by + sn * bx", KIN_TESTS),
    Mutation("consistent coupling ratio inverted, batched kernel", M + "kinematics.py",
             "ratio = s[i] / s[i + 1]", "ratio = s[i + 1] / s[i]", KIN_TESTS),
    Mutation("consistent coupling ratio inverted, single path", M + "kinematics.py",
             "ratio = s[i] / s[i + 1]", "ratio = s[i + 1] / s[i]", KIN_TESTS, occurrence=1),
    Mutation("coupling rotation sign flipped, batched kernel", M + "kinematics.py",
             "dx = c * bx[i + 1] + sn * by[i + 1]", "dx = c * bx[i + 1] - sn * by[i + 1]",
             KIN_TESTS),
    Mutation("CRC check removed", H + "protocol.py",
             "if crc != crc16(body[: expected - CRC.size]):", "if False:",
             ("test/test_protocol.py",)),
    Mutation("tension clip dropped", H + "controller.py",
             "return np.clip(tension_command, cfg.tension_min, cfg.tension_max)",
             "return np.asarray(tension_command, dtype=float)", ("test/test_controller.py",)),
    Mutation("abort comparison inverted", H + "driver.py",
             "over = tension > cfg.controller.abort_tension",
             "over = tension < cfg.controller.abort_tension",
             ("test/test_driver.py::test_over_tension_abort_latches_until_reset",)),
    Mutation("gravity sign flipped in the rod", "tendon_arm_ros/physics/rod.py",
             "distal_mass[..., None] * g[None, None, :]",
             "-distal_mass[..., None] * g[None, None, :]", ("test/test_physics.py",)),
    Mutation("rod weight doubled", "tendon_arm_ros/physics/rod.py",
             "m = mass_after[i] + rho[i] * (L[i] - sl)",
             "m = mass_after[i] + 2.0 * rho[i] * (L[i] - sl)", ("test/test_physics.py",)),
    Mutation("doctor: noise-floor gate removed", D, "if ref_heldout <= rules.noise_factor * floor:",
             "if False:", DOCTOR_TESTS),
    Mutation("doctor: minimum-gain gate removed", D, "if gain < rules.min_gain:", "if False:",
             DOCTOR_TESTS),
    Mutation("doctor: share-explained gate removed", D, "if explained < rules.min_explained:",
             "if False:", DOCTOR_TESTS),
    Mutation("doctor: information-criterion sign flipped", D,
             "if delta_ic > -rules.ic_threshold:", "if -delta_ic > -rules.ic_threshold:",
             DOCTOR_TESTS),
    Mutation("doctor: plausibility gate removed", D, "    if not plausible:\n",
             "    if False:\n", DOCTOR_TESTS),
    Mutation("friction coefficient doubled in the rod", "tendon_arm_ros/physics/rod.py",
             "mu_sign = -setup.friction * direction", "mu_sign = -2.0 * setup.friction * direction",
             ("test/test_friction.py", "test/test_physics_sequence.py")),
    Mutation("friction direction reversed in the rod", "tendon_arm_ros/physics/rod.py",
             "mu_sign = -setup.friction * direction", "mu_sign = setup.friction * direction",
             ("test/test_friction.py",)),
    Mutation("capstan wrap ignored in the augmented model", M + "augmented.py",
             "wrap = np.cumsum(turn, axis=1) - 0.5 * turn", "wrap = 0.0 * turn",
             ("test/test_friction.py", "test/test_augmented.py")),
    Mutation("augmented friction coefficient doubled", M + "augmented.py",
             "factor = np.exp(-v.friction * sigma", "factor = np.exp(-2.0 * v.friction * sigma",
             ("test/test_friction.py", "test/test_augmented.py")),
    Mutation("paper helix turns 3 times instead of 2", M + "trajectory.py",
             "PAPER_HELIX_TURNS = 2.0", "PAPER_HELIX_TURNS = 3.0",
             ("test/test_paper_trajectories.py",)),
    Mutation("paper line end point moved", M + "trajectory.py",
             "PAPER_LINE_END = (0.5, -0.4, -1.2)", "PAPER_LINE_END = (0.5, -0.4, -1.1)",
             ("test/test_paper_trajectories.py",)),
)

# Operator sweep: every comparison, arithmetic and boolean operator of these functions
# flipped one at a time (``--sweep``), against the tests of that module.
SWEEP: tuple[tuple[str, tuple[str, ...], tuple[str, ...]], ...] = (
    # single's per-section transforms are local_frames (shared with section_ends)
    (M + "kinematics.py", ("bending", "single", "local_frames", "arc_lengths",
                           "bending_vectors"), KIN_TESTS),
    (M + "kinematics.py", ("section_ends",), ("test/test_frames.py",)),
    (H + "controller.py", ("clip_command", "step", "_feedforward_rate", "interpolate_efforts"),
     ("test/test_controller.py",)),
    (H + "protocol.py", ("feed", "_check", "encode_frame"), ("test/test_protocol.py",)),
    (D, ("judge",), DOCTOR_TESTS),
)

_SWAP_CMP = {ast.Lt: ast.GtE, ast.GtE: ast.Lt, ast.Gt: ast.LtE, ast.LtE: ast.Gt,
             ast.Eq: ast.NotEq, ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is,
             ast.In: ast.NotIn, ast.NotIn: ast.In}
_SWAP_BIN = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult}
_SWAP_BOOL = {ast.And: ast.Or, ast.Or: ast.And}


def _offsets(text: str) -> list[int]:
    starts, pos = [0], 0
    for line in text.splitlines(keepends=True):
        pos += len(line)
        starts.append(pos)
    return starts


def sweep_mutations(path: str, functions: tuple[str, ...], tests: tuple[str, ...]
                    ) -> list[Mutation]:
    """One mutation per operator inside ``functions`` (methods included) of ``path``."""
    text = (REPO / path).read_text()
    tree = ast.parse(text)
    line_start = _offsets(text)
    out: list[Mutation] = []
    for fn in ast.walk(tree):
        if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef) or fn.name not in functions:
            continue
        in_text = {id(n) for js in ast.walk(fn) if isinstance(js, ast.JoinedStr)
                   for n in ast.walk(js)}  # message formatting: not a rule
        for node in ast.walk(fn):
            if id(node) in in_text:
                continue
            variants: list[tuple[str, ast.AST]] = []
            if isinstance(node, ast.Compare):
                for k, op in enumerate(node.ops):
                    if type(op) in _SWAP_CMP:
                        ops = list(node.ops)
                        ops[k] = _SWAP_CMP[type(op)]()
                        variants.append((type(op).__name__, ast.Compare(node.left, ops,
                                                                        node.comparators)))
            elif isinstance(node, ast.BinOp) and type(node.op) in _SWAP_BIN:
                variants.append((type(node.op).__name__,
                                 ast.BinOp(node.left, _SWAP_BIN[type(node.op)](), node.right)))
            elif isinstance(node, ast.BoolOp):
                variants.append((type(node.op).__name__,
                                 ast.BoolOp(_SWAP_BOOL[type(node.op)](), node.values)))
            elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.Not):
                variants.append((type(node.op).__name__, node.operand))
            for label, mutated in variants:
                a = line_start[node.lineno - 1] + node.col_offset
                b = line_start[node.end_lineno - 1] + node.end_col_offset
                old = text[a:b]
                new = f"({ast.unparse(mutated)})"
                occurrence = text[:a].count(old) if old else 0
                # the occurrence index must point at this very span
                m = Mutation(f"{Path(path).name}:{node.lineno} {fn.name}: {label} in "
                             f"`{' '.join(old.split())[:60]}`", path, old, new, tests,
                             occurrence=occurrence)
                if text[:a].count(old) == occurrence and m.apply(text) is not None:
                    out.append(m)
    return out


@dataclass
class Outcome:
    mutation: Mutation
    status: str  # caught / survived / stale / timeout
    seconds: float
    detail: str = ""
    failed: list[str] = field(default_factory=list)


def _copy_repo(dest: Path) -> Path:
    """A copy of the repository beside a link to the shared reference data (tests read
    ``<repo>/../shared``)."""
    repo = dest / "repo"
    shutil.copytree(REPO, repo, ignore=IGNORE, symlinks=True)
    shared = REPO.parent / "shared"
    if shared.exists():
        (dest / "shared").symlink_to(shared.resolve())
    return repo


def _pytest(repo: Path, tests: tuple[str, ...], timeout: float) -> tuple[int, str]:
    env = dict(os.environ, PYTHONPATH=str(repo), PYTHONDONTWRITEBYTECODE="1",
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
           "--timeout", str(int(timeout)), "-W", "ignore::DeprecationWarning", *tests]
    try:
        proc = subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True,
                              timeout=timeout + 60)
    except subprocess.TimeoutExpired:
        return -1, "timeout"
    return proc.returncode, proc.stdout + proc.stderr


def run_one(m: Mutation, timeout: float) -> Outcome:
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="mutant_") as tmp:
        repo = _copy_repo(Path(tmp))
        target = repo / m.path
        mutated = m.apply(target.read_text()) if target.exists() else None
        if mutated is None:
            return Outcome(m, "stale", 0.0, f"snippet not found in {m.path}: {m.old!r}")
        target.write_text(mutated)
        code, out = _pytest(repo, m.tests, timeout)
    failed = [ln.split(" ", 1)[1].split(" - ")[0] for ln in out.splitlines()
              if ln.startswith(("FAILED ", "ERROR "))]
    if code == -1:
        status = "caught (timeout)"
    elif code == 0:
        status = "survived"
    elif code in (1, 2, 3):
        status = "caught"
    else:
        status = f"error (pytest exit {code})"
    return Outcome(m, status, time.monotonic() - t0, out[-1500:] if status != "caught" else "",
                   failed)


def check_baseline(tests: set[str], timeout: float) -> None:
    """The unmutated copy passes the tests (else every mutant would look caught), and
    imports the copy, not the installed package."""
    with tempfile.TemporaryDirectory(prefix="mutant_base_") as tmp:
        repo = _copy_repo(Path(tmp))
        probe = subprocess.run([sys.executable, "-c", f"import {PKG}; print({PKG}.__file__)"],
                               cwd=repo, env=dict(os.environ, PYTHONPATH=str(repo)),
                               capture_output=True, text=True)
        if not probe.stdout.strip().startswith(str(repo)):
            sys.exit(f"mutate: the copy's package is not the one imported: {probe.stdout}"
                     f"{probe.stderr}")
        code, out = _pytest(repo, tuple(sorted(tests)), timeout)
        if code != 0:
            sys.exit(f"mutate: the tests fail without any mutation:\n{out[-3000:]}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--jobs", type=int, default=2, help="mutants run side by side (2)")
    ap.add_argument("--sweep", action="store_true", help="add the operator sweep")
    ap.add_argument("--sample", type=int, default=0,
                    help="run only N sweep mutants, drawn with a fixed seed (0: all)")
    ap.add_argument("--only", action="append", default=[],
                    help="run the mutations whose name contains this text (repeatable)")
    ap.add_argument("--list", action="store_true", help="list the mutations and exit")
    ap.add_argument("--timeout", type=float, default=600.0, help="per mutant, s (600)")
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip the check that the unmutated tests pass")
    args = ap.parse_args(argv)

    named = list(NAMED)
    swept: list[Mutation] = []
    if args.sweep:
        for path, functions, tests in SWEEP:
            swept += sweep_mutations(path, functions, tests)
        if args.sample and args.sample < len(swept):
            swept = random.Random(15).sample(swept, args.sample)
    todo = named + swept
    if args.only:
        todo = [m for m in todo if any(s in m.name for s in args.only)]
    if args.list:
        for m in todo:
            target = REPO / m.path
            stale = not target.exists() or m.apply(target.read_text()) is None
            print(f"{'STALE ' if stale else ''}{m.name}  [{m.path}]  -> {' '.join(m.tests)}")
        return 0
    if not args.no_baseline:
        check_baseline({t for m in todo for t in m.tests}, args.timeout)

    t0 = time.monotonic()
    done = [0]

    def run(m: Mutation) -> Outcome:
        o = run_one(m, args.timeout)
        done[0] += 1
        print(f"[{done[0]}/{len(todo)} {time.monotonic() - t0:5.0f} s] {o.status}: {m.name}",
              file=sys.stderr, flush=True)
        return o

    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        outcomes = list(pool.map(run, todo))
    print("| mutation | where | result | caught by |")
    print("|---|---|---|---|")
    for o in outcomes:
        by = ", ".join(f"`{f.split('::')[-1]}`" for f in o.failed[:2]) or "—"
        print(f"| {o.mutation.name} | `{o.mutation.path.removeprefix(PKG + '/')}` | "
              f"{o.status} | {by} |")
    for o in outcomes:
        if o.status not in ("caught", "caught (timeout)"):
            print(f"\n--- {o.status}: {o.mutation.name}\n{o.detail}", file=sys.stderr)
    counts: dict[str, int] = {}
    for o in outcomes:
        counts[o.status] = counts.get(o.status, 0) + 1
    print(f"\n{len(outcomes)} mutants in {time.monotonic() - t0:.0f} s: "
          + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())))
    bad_named = [o for o in outcomes if o.mutation in NAMED
                 and o.status not in ("caught", "caught (timeout)")]
    return 1 if bad_named else 0


if __name__ == "__main__":
    sys.exit(main())
