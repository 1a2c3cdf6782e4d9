"""Recordings with a known hidden effect, for the doctor's tests (helpers, no tests).

The truth here is the doctor's own augmented model (fast, exact); the prover's
tests use the physics simulator."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from tendon_arm_ros.model.arm_file import load_arm
from tendon_arm_ros.model.augmented import AugmentedModel
from tendon_arm_ros.recordings import Recording
from tendon_arm_ros.recordings.excitation_schedule import ScheduleOptions, build_schedule

STATIONS = np.array([[1, 1.0], [2, 1.0], [3, 0.5], [3, 1.0]])


@lru_cache(maxsize=1)
def nominal_arm():
    return load_arm().with_variant("consistent")


def schedule_tensions(steps: int = 2, sweep: int = 6, combined: int = 6, cycles: int = 2):
    arm = nominal_arm()
    sch = build_schedule(arm, ScheduleOptions(steps=steps, sweep_angles=sweep,
                                              combined=combined, cycles=cycles))
    t = np.array([p.tensions for p in sch.sequence])
    ids = np.array([p.pose_id for p in sch.sequence])
    return np.repeat(t, 2, axis=0), np.repeat(ids, 2)  # two samples per hold


def recording_with(effects: dict, noise: float = 3e-4, seed: int = 0, **schedule) -> Recording:
    arm = nominal_arm()
    t, seg = schedule_tensions(**schedule)
    truth = AugmentedModel(arm, effects)
    rng = np.random.default_rng(seed)
    true_t = t
    lc_gain = effects.get("load_cell_gain", {}).get("gain")
    lc_bias = effects.get("load_cell_bias", {}).get("bias")
    if lc_gain is not None or lc_bias is not None:  # the recording holds what the cells report
        truth = AugmentedModel(arm, {k: v for k, v in effects.items()
                                     if not k.startswith("load_cell")})
        t = t * np.asarray(lc_gain if lc_gain is not None else 1.0) \
            + np.asarray(lc_bias if lc_bias is not None else 0.0)
    markers = truth.markers(true_t, STATIONS) + rng.normal(0.0, noise, (t.shape[0], 4, 3))
    return Recording(time=np.arange(t.shape[0]) * 0.25, tensions=t, marker_stations=STATIONS,
                     markers=markers, segment=seg, source="synthetic.csv")
