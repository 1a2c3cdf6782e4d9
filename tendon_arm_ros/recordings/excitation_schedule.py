"""The excitation schedule ``tendon-arm record`` drives the arm through (pure numpy).

A schedule is a list of *poses* (nine tensions each) visited in order: a linear
ramp of ``ramp`` seconds to each pose, then a hold of ``hold`` seconds.  Its
parts, and what each one makes visible (docs/recordings.md has the table):

1. ``pretension``: every tendon at the pretension, the straight reference
   (load-cell offsets, gravity sag of the straight arm).
2. ``tendon_steps``: each tendon alone, loaded in steps up to its level and
   unloaded in the same steps down (B and radius per section, load-cell gain per
   channel; loading vs unloading separates friction hysteresis and backlash).
3. ``plane_sweep``: per section, a fixed-magnitude bend swept through the full
   circle of bending planes with two neighbouring tendons sharing the load
   (plane offsets, eq. (18); routing-radius asymmetry; torsion; gravity, which
   depends on the plane once the arm is not vertical).
4. ``combined``: seeded random multi-section poses (the coupling rule, axial
   compliance K through the through-tension, non-constant curvature along the arc).

The whole list is repeated ``cycles`` times; a pose keeps its ``pose_id`` in
every cycle, so grouped hold-out leaves out a pose entirely.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model.kinematics import TENDON_ANGLES
from ..model.params import ArmParams

PARTS = ("pretension", "tendon_steps", "plane_sweep", "combined")


class ScheduleError(ValueError):
    """Schedule options that make no sense (negative times, levels above the limits)."""


@dataclass(frozen=True)
class HeldPose:
    """One pose of an identification schedule: nine tensions held for a while."""

    pose_id: int
    part: str
    label: str
    tensions: np.ndarray  # (9,) N


@dataclass(frozen=True)
class ScheduleOptions:
    hold: float = 1.0                  # s at each pose
    ramp: float = 0.5                  # s of linear ramp into each pose
    steps: int = 4                     # load steps per tendon (each way)
    sweep_angles: int = 12             # bending planes per section
    sweep_fraction: float = 0.7        # sweep magnitude, fraction of the section's level
    combined: int = 16                 # random multi-section poses
    cycles: int = 2                    # repetitions of the whole list
    pretension: float = 2.0            # N on every tendon
    levels: tuple[float, ...] | None = None  # N per section; default from the arm's limits
    parts: tuple[str, ...] = PARTS
    seed: int = 0


@dataclass
class Schedule:
    poses: list[HeldPose]
    hold: float
    ramp: float
    cycles: int
    metadata: dict[str, str] = field(default_factory=dict)

    @property
    def sequence(self) -> list[HeldPose]:
        """Poses in the order visited (all cycles)."""
        return self.poses * self.cycles

    @property
    def step_duration(self) -> float:
        return self.ramp + self.hold

    @property
    def duration(self) -> float:
        return len(self.sequence) * self.step_duration

    def __len__(self) -> int:
        return len(self.sequence)

    def truncated(self, n: int) -> Schedule:
        """The first ``n`` poses of one cycle (for short test sessions)."""
        return Schedule(self.poses[:n], self.hold, self.ramp, 1, dict(self.metadata))

    def at(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Commanded tensions (M, 9) and pose ids (M,) at times ``t`` (s from the start).

        Before 0 the first pose's pretension start; after the end the last pose is held.
        The ramp interpolates linearly from the previous pose (the pose id during a ramp
        is the pose being approached)."""
        seq = self.sequence
        targets = np.array([p.tensions for p in seq])
        ids = np.array([p.pose_id for p in seq])
        start = np.vstack([seq[0].tensions[None] * 0 + self._rest(), targets[:-1]])
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        k = np.clip((tt // self.step_duration).astype(int), 0, len(seq) - 1)
        local = np.clip(tt - k * self.step_duration, 0.0, None)
        w = np.clip(local / self.ramp, 0.0, 1.0) if self.ramp > 0 else np.ones_like(local)
        w = np.where(tt >= self.duration, 1.0, w)
        out = start[k] + w[:, None] * (targets[k] - start[k])
        return out, ids[k]

    def _rest(self) -> np.ndarray:
        return np.full(9, float(self.metadata.get("pretension", "0")))

    def index_at(self, t: float) -> int:
        """Index in :attr:`sequence` of the pose being approached or held at ``t``."""
        return int(np.clip(t // self.step_duration, 0, len(self.sequence) - 1))


def default_levels(arm: ArmParams) -> np.ndarray:
    """Per-section step level: 80 % of the tension cap, and at most half of the largest
    through-tension that keeps the section's arc length above its limit (eq. (6), 3K)."""
    return np.minimum(0.8 * arm.limits.tension_max, 0.5 * arm.max_through_tension())


def plane_shares(angle: float) -> np.ndarray:
    """Non-negative tensions (3,) of one section's tendons whose moment sum, eq. (9), is the
    unit vector at ``angle``: the two tendons either side of the angle share it (the third
    stays at zero extra tension), so the bend magnitude is the same in every plane."""
    u = np.array([np.cos(angle), np.sin(angle)])
    e = np.stack([np.cos(TENDON_ANGLES), np.sin(TENDON_ANGLES)], axis=1)  # (3, 2)
    for j in range(3):
        k = (j + 1) % 3
        c = np.linalg.solve(np.stack([e[j], e[k]], axis=1), u)
        if c.min() >= -1e-12:
            out = np.zeros(3)
            out[[j, k]] = np.clip(c, 0.0, None)
            return out
    raise AssertionError("three tendons 120 degrees apart span every direction")


def _limit_through_tension(arm: ArmParams, t: np.ndarray) -> np.ndarray:
    """Scale a pose down until every section's through-tension is within its limit."""
    per_section = t.reshape(arm.n_sections, 3).sum(axis=1)
    through = np.cumsum(per_section[::-1])[::-1]
    scale = np.min(np.where(through > 0, arm.max_through_tension() / np.maximum(through, 1e-12),
                            np.inf))
    return t * min(1.0, 0.95 * scale) if np.isfinite(scale) else t


def build_schedule(arm: ArmParams, options: ScheduleOptions | None = None) -> Schedule:
    """The default excitation schedule for ``arm`` (see the module docstring)."""
    o = options or ScheduleOptions()
    if o.hold <= 0 or o.ramp < 0:
        raise ScheduleError(f"need hold > 0 and ramp >= 0 s, got hold={o.hold}, ramp={o.ramp}")
    if o.steps < 1 or o.sweep_angles < 3 or o.combined < 0 or o.cycles < 1:
        raise ScheduleError("need steps >= 1, sweep_angles >= 3, combined >= 0, cycles >= 1")
    unknown = set(o.parts) - set(PARTS)
    if unknown or not o.parts:
        raise ScheduleError(f"unknown schedule part(s) {sorted(unknown)}; parts: {PARTS}")
    n = arm.n_sections
    levels = default_levels(arm) if o.levels is None else np.asarray(o.levels, dtype=float)
    if levels.shape != (n,) or np.any(levels <= 0):
        raise ScheduleError(f"levels must be {n} positive tensions (N), got {o.levels}")
    if np.any(levels > arm.limits.tension_max):
        raise ScheduleError(f"levels {levels.tolist()} exceed tension_max "
                            f"{arm.limits.tension_max} N")
    if not arm.limits.tension_min <= o.pretension < levels.min():
        raise ScheduleError(f"pretension {o.pretension} N must be within "
                            f"[tension_min {arm.limits.tension_min}, the smallest level)")
    base = np.full(arm.n_tendons, o.pretension)
    poses: list[HeldPose] = []

    def add(part: str, label: str, t: np.ndarray) -> None:
        t = np.clip(_limit_through_tension(arm, t), arm.limits.tension_min,
                    arm.limits.tension_max)
        poses.append(HeldPose(len(poses), part, label, t))

    if "pretension" in o.parts:
        add("pretension", "all tendons at pretension", base.copy())
    if "tendon_steps" in o.parts:
        fractions = np.arange(1, o.steps + 1) / o.steps
        for k, name in enumerate(arm.joint_names):
            sec = k // 3
            for direction, fr in (("load", fractions), ("unload", fractions[::-1][1:])):
                for f in fr:
                    t = base.copy()
                    t[k] = o.pretension + f * (levels[sec] - o.pretension)
                    add("tendon_steps", f"{name} {direction} {100 * f:.0f} %", t)
            add("tendon_steps", f"{name} unload to pretension", base.copy())
    if "plane_sweep" in o.parts:
        angles = np.arange(o.sweep_angles) * (2 * np.pi / o.sweep_angles)
        for sec in range(n):
            amp = o.sweep_fraction * levels[sec]
            for a in angles:
                t = base.copy()
                t[3 * sec:3 * sec + 3] += amp * plane_shares(a)
                add("plane_sweep", f"section {sec + 1} plane {np.degrees(a):.0f} deg", t)
    if "combined" in o.parts and o.combined:
        rng = np.random.default_rng(o.seed)
        for c in range(o.combined):
            t = base.copy()
            for sec in range(n):
                a = rng.uniform(0, 2 * np.pi)
                t[3 * sec:3 * sec + 3] += rng.uniform(0.2, 0.8) * levels[sec] * plane_shares(a)
            add("combined", f"combined pose {c + 1}", t)
    meta = {"schedule": "tendon_arm default excitation", "parts": ",".join(o.parts),
            "hold_s": repr(o.hold), "ramp_s": repr(o.ramp), "cycles": str(o.cycles),
            "levels_N": ",".join(f"{v:g}" for v in levels), "pretension": repr(o.pretension),
            "seed": str(o.seed)}
    return Schedule(poses, o.hold, o.ramp, o.cycles, meta)
