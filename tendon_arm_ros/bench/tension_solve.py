"""The tension solve of displacement-driven arms, (D1) of ``model/displacement.py``:
a sweep of the shared real recordings over the parameters a fit can visit (every
solution checked against (D1) itself), and the speed against the previous solver.

``python -m tendon_arm_ros.bench.tension_solve`` runs the full sweep; ``run(quick)``
gives the bench rows (``tendon-arm bench --section model``)."""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..model import displacement as disp
from ..model.params import ArmParams

SECTION = "model"
REPO = Path(__file__).resolve().parents[2]
ARM_FILE = REPO / "config" / "robots" / "opencr_v4.yaml"
MAPPING_FILE = REPO / "config" / "robots" / "opencr_v4_mapping.yaml"
RECORDINGS = ("tdcr_sysid_20260511-183002_train.csv", "tdcr_sysid_20260511-183002_val.csv")
# the grid: series stiffness up to the calibration's bound (20x the file's 3000 N/m),
# pretension 0-30 N, bending stiffness 0.1-10x, a short and a long distal section
STIFFNESS = (300.0, 3000.0, 15000.0, 60000.0)  # N/m
PRETENSION = (0.0, 2.0, 10.0, 20.0, 30.0)  # N
BENDING_SCALE = (0.1, 0.3, 1.0, 3.0, 10.0)
DISTAL_SCALE = (0.5, 1.0, 2.0)  # distal section length, times the file's
VARIANTS = ("consistent", "paper")
SMOOTHING = (0.0, 0.5)  # N


class _PreviousPaths:
    """The closed-form path lengths as the previous solver had them (``consistent`` only;
    the ``paper`` variant went through the complex step), so that the speed is compared
    with the previous solver as a whole."""

    def __init__(self, arm: ArmParams) -> None:
        p = disp.QuadraticPaths(arm)
        self.C, self.S, self.L, self.A = p.C, p.S, p.L, p.A

    def _parts(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.L - t @ self.S.T, np.einsum("mj,kqj->mkq", t, self.A)

    def lengths(self, t: np.ndarray) -> np.ndarray:
        s, a = self._parts(t)
        return np.einsum("mk,mkq,kq->mq", s, 1.0 - a, self.C)

    def jacobian(self, t: np.ndarray) -> np.ndarray:
        s, a = self._parts(t)
        return (-np.einsum("kq,kj,mkq->mqj", self.C, self.S, 1.0 - a)
                - np.einsum("kq,mk,kqj->mqj", self.C, s, self.A))


def previous_newton(arm: ArmParams, displacements: np.ndarray, tolerance: float = 1e-9,
                    max_iterations: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """The solver this project used before (kept to compare numbers and speed): Newton
    on ``t - max(0, h(t))`` projected onto ``t >= 0``, halving steps that do not lower
    ``|F|``.  Returns the tensions and, per sample, whether it converged."""
    act = disp.actuation_of(arm)
    q = disp.check_displacements(arm, displacements)
    fast = _PreviousPaths(arm) if arm.variant == "consistent" else None
    lengths = fast.lengths if fast else (lambda t: disp.path_lengths(arm, t))
    jac = fast.jacobian if fast else (lambda t: disp.path_length_jacobian(arm, t))
    k, t0, l0 = act.series_stiffness, act.pretension, disp.rest_path_lengths(arm)
    width = act.slack_smoothing
    M, nt = q.shape
    base = t0 + k * (q - l0)

    def residual(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g, dg = disp._slack(base + k * lengths(t), width)
        return t - g, dg

    t = disp._slack(base + k * l0, width)[0]
    F, dg = residual(t)
    eye = np.eye(nt)
    for _ in range(max_iterations):
        Jf = eye[None] - (dg * k)[:, :, None] * jac(t)
        step = np.linalg.solve(Jf, F[..., None])[..., 0]
        alpha = np.ones(M)
        norm0 = np.linalg.norm(F, axis=1)
        for _ in range(12):
            t_new = np.maximum(t - alpha[:, None] * step, 0.0)
            F_new, dg_new = residual(t_new)
            worse = np.linalg.norm(F_new, axis=1) > norm0 * (1.0 - 1e-4 * alpha) + 1e-12
            if not worse.any():
                break
            alpha = np.where(worse, 0.5 * alpha, alpha)
        change = np.max(np.abs(t_new - t), axis=1)
        t, F, dg = t_new, F_new, dg_new
        if np.all((change < tolerance) | (np.max(np.abs(F), axis=1) < tolerance)):
            break
    return t, np.max(np.abs(F), axis=1) <= 1e3 * tolerance


def d1_violation(arm: ArmParams, displacements: np.ndarray, tensions: np.ndarray
                 ) -> dict[str, float]:
    """How far ``tensions`` are from (D1), computed from (D1) itself (N): the fixed-point
    residual ``|t - max(0, h(t))|`` (or its softplus), the most negative tension, and the
    largest ``h`` of a tendon at zero tension (complementarity: ``h <= 0`` where slack)."""
    act = disp.actuation_of(arm)
    q = np.asarray(displacements, dtype=float)
    h = act.pretension + act.series_stiffness * (
        q - disp.rest_path_lengths(arm) + disp.path_lengths(arm, tensions))
    g = disp._slack(h, act.slack_smoothing)[0]
    out = {"fixed_point": float(np.max(np.abs(tensions - g))),
           "negative_tension": float(max(0.0, -np.min(tensions)))}
    if act.slack_smoothing <= 0:
        slack = tensions <= 0
        out["slack_but_pulled"] = float(np.max(h[slack], initial=0.0).clip(0.0))
    return out


def min_symmetric_eigenvalue(arm: ArmParams, tensions: np.ndarray) -> float:
    """Smallest eigenvalue of the symmetric part of ``dG/dt = I - k dl/dt`` over the
    samples: >= 1 where the arm's compliance ``-dl/dt`` has a positive semidefinite
    symmetric part (then ``dG/dt`` is a P-matrix, ``model/displacement.py``)."""
    if tensions.shape[0] == 0:
        return float("inf")
    k = disp.actuation_of(arm).series_stiffness
    G = np.eye(arm.n_tendons)[None] - k[None, :, None] * disp.QuadraticPaths(arm).jacobian(
        tensions)
    return float(np.linalg.eigvalsh(0.5 * (G + np.transpose(G, (0, 2, 1)))).min())


@dataclass
class SweepResult:
    parameter_sets: int = 0
    samples: int = 0
    failures: int = 0
    worst_fixed_point_n: float = 0.0
    worst_negative_n: float = 0.0
    worst_slack_pulled_n: float = 0.0
    max_iterations: int = 0
    min_sym_eigenvalue: float = np.inf  # of (dG/dt + dG/dt^T) / 2 at the solutions
    seconds: float = 0.0
    failed: list[str] | None = None

    def line(self) -> str:
        return (f"{self.parameter_sets} parameter sets x samples = {self.samples} solves, "
                f"{self.failures} not solved; worst (D1) residual {self.worst_fixed_point_n:.2e}"
                f" N, most negative tension {self.worst_negative_n:.1e} N, largest h of a "
                f"slack tendon {self.worst_slack_pulled_n:.1e} N; at most "
                f"{self.max_iterations} iterations; smallest eigenvalue of the symmetric "
                f"part of dG/dt {self.min_sym_eigenvalue:.6f}; {self.seconds:.1f} s")


def grid_arms(arm: ArmParams, *, variants=VARIANTS, smoothing=SMOOTHING
              ) -> Iterator[tuple[str, ArmParams]]:
    lengths = arm.lengths
    for variant, w, k, t0, b, d in itertools.product(variants, smoothing, STIFFNESS, PRETENSION,
                                                      BENDING_SCALE, DISTAL_SCALE):
        L = lengths.copy()
        L[-1] *= d
        K = arm.axial_stiffness.copy()
        K[-1] /= d  # the same rod: K = E A / (3 L)
        a = arm.replace(
            variant=variant, lengths=L, axial_stiffness=K,
            bending_stiffness=arm.bending_stiffness * b,
            segment_stiffness=tuple(s * b for s in arm.segment_stiffness),
            actuation={"mode": "displacement", "series_stiffness": k, "pretension": t0,
                       "slack_smoothing": w})
        yield (f"{variant}, w={w:g} N, k={k:g} N/m, t0={t0:g} N, B x{b:g}, distal x{d:g}", a)


def sweep(displacements: np.ndarray, arm: ArmParams | None = None, **grid) -> SweepResult:
    from ..model.arm_file import load_arm

    arm = arm if arm is not None else load_arm(ARM_FILE)
    out = SweepResult(failed=[])
    t_start = time.perf_counter()
    for name, a in grid_arms(arm, **grid):
        sol = disp.solve_d1(a, displacements)
        out.parameter_sets += 1
        out.samples += displacements.shape[0]
        out.failures += sol.n_unsolved
        out.max_iterations = max(out.max_iterations, int(sol.iterations.max()))
        for row, why in sol.failures()[:3]:
            out.failed.append(f"{name}: sample {row}: {why}")
        ok = sol.solved
        v = d1_violation(a, displacements[ok], sol.tensions[ok])
        out.worst_fixed_point_n = max(out.worst_fixed_point_n, v["fixed_point"])
        out.worst_negative_n = max(out.worst_negative_n, v["negative_tension"])
        out.worst_slack_pulled_n = max(out.worst_slack_pulled_n, v.get("slack_but_pulled", 0.0))
        out.min_sym_eigenvalue = min(out.min_sym_eigenvalue,
                                     min_symmetric_eigenvalue(a, sol.tensions[ok]))
    out.seconds = time.perf_counter() - t_start
    return out


def shared_displacements(data_dir: Path) -> np.ndarray:
    """Both recordings of the shared v4 data, through the project's mapping (m)."""
    from ..recordings.third_party import load_mapping, read_third_party

    mapping = load_mapping(MAPPING_FILE)
    return np.vstack([read_third_party(data_dir / name, mapping).displacements
                      for name in RECORDINGS])


DATA_DIR = REPO.parent / "shared" / "data" / "real" / "opencr_mujoco_v4"


def run(quick: bool = False) -> list:
    """Bench rows: the solve on the v4 recordings against the previous solver, timed in
    alternation, at the file's parameters and at the reproducer of issue 22."""
    from ..model.arm_file import load_arm
    from .common import BenchRow, paired_median_times

    if not (DATA_DIR / RECORDINGS[0]).is_file():
        return []
    q = shared_displacements(DATA_DIR)[::4 if quick else 1]
    arm = load_arm(ARM_FILE)
    stiff = arm.replace(actuation={**arm.actuation, "series_stiffness": 60000.0,
                                   "pretension": 20.0})
    cases = [("v4 arm file", arm), ("v4, k = 60000 N/m, t0 = 20 N", stiff)]
    if not quick:
        cases.insert(1, ("v4, paper variant", arm.replace(variant="paper")))
    rows = []
    for label, a in cases:
        old_t, new_t = paired_median_times(lambda a=a: previous_newton(a, q),
                                           lambda a=a: disp.solve_d1(a, q),
                                           repeat=2 if quick else 10)
        _, ok = previous_newton(a, q)
        sol = disp.solve_d1(a, q)
        rows.append(BenchRow(
            SECTION, f"(D1) tensions, {q.shape[0]} samples of the v4 recordings, {label}",
            new_t, "s", "previous solver (projected Newton)", old_t,
            note=f"unsolved: {sol.n_unsolved} (previous: {int(np.count_nonzero(~ok))})"))
    return rows


def main() -> int:
    import argparse

    from ..model.arm_file import load_arm

    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--data", type=Path, default=DATA_DIR, help="the v4 recordings")
    p.add_argument("--every", type=int, default=1, help="use every N-th sample")
    args = p.parse_args()
    q = shared_displacements(args.data)[::args.every]
    res = sweep(q, load_arm(ARM_FILE))
    print(res.line())
    for f in res.failed[:20]:
        print("  ", f)
    return 1 if res.failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
