"""Benchmarks of the mismatch doctor, each beside a baseline from the same run.

* the augmented gravity model (sub-arcs, load fixed point) against the Cosserat
  simulator on the same poses: how much cheaper the model the doctor fits is;
* one full diagnosis (13 candidates, forward selection) of a 500-sample,
  4-marker recording against the recordings engineer's calibration (B and plane
  offsets, no bootstrap) of the same recording;
* the same diagnosis with the selection conditional on the current model against the
  older shortlist selection, on a recording of the ``paper`` nominal file with gravity
  on top (right answer: coupling + gravity).

The prover's default run, new selection against the old one on the same plan, is the
opt-in section ``prove`` (``tendon-arm bench --section prove``; it takes two full
prover runs).
"""

from __future__ import annotations

import time

import numpy as np

from .common import BenchRow, median_time


def _recording(n_samples: int, effects: tuple[str, ...] = ("gravity",)):
    from ..diagnosis.prove import TrialSpec, generate
    from ..model.arm_file import load_arm

    spec = TrialSpec(0, 7, effects, 3e-4, n_samples=n_samples)
    rec, arm, _truth, source = generate(spec, load_arm(), source="augmented")
    return rec, arm, source


def run(quick: bool = False) -> list[BenchRow]:
    from ..calibration.arm_fit import Calibrator
    from ..diagnosis.doctor import Doctor
    from ..model.arm_file import load_arm
    from ..model.augmented import AugmentedModel
    from ..physics import PhysicsParams, solve_many
    from .shortlist_search import ShortlistSearch

    rows: list[BenchRow] = []
    arm = load_arm().with_variant("consistent")
    poses = np.random.default_rng(0).uniform(0.0, 40.0, (20 if quick else 100, 9))
    block = {"vector": [3.0, 0.0, -9.3], "linear_density": [0.03, 0.02, 0.01]}
    model = AugmentedModel(arm, {"gravity": block})
    stations = np.array([[1, 1.0], [2, 1.0], [3, 0.5], [3, 1.0]])
    t_model = median_time(lambda: model.markers(poses, stations), repeat=3 if quick else 10,
                          warmup=1)
    physics = PhysicsParams.from_dict({"gravity": block})
    t0 = time.perf_counter()
    solve_many(arm, poses, physics=physics)
    t_rod = time.perf_counter() - t0
    rows.append(BenchRow("diagnosis", f"augmented gravity model, {len(poses)} poses",
                         t_model, "s", "Cosserat solve_many, same poses", t_rod,
                         target="fast enough to fit", note="ratio = rod / model"))
    n = 200 if quick else 500
    rec, nominal, source = _recording(n)
    t0 = time.perf_counter()
    doc = Doctor().fit(rec, nominal)
    t_doc = time.perf_counter() - t0
    t0 = time.perf_counter()
    Calibrator(nominal, "B,plane_offset", n_bootstrap=0, n_folds=0).fit(rec)
    t_cal = time.perf_counter() - t0
    rows.append(BenchRow("diagnosis", f"diagnose {rec.n_samples}-sample 4-marker recording "
                         f"(verdict {doc.diagnosis_.verdict})", t_doc, "s",
                         "calibrate B + plane offsets, same recording", t_cal,
                         target="<= 20 s", note=f"truth gravity, generator {source}"))
    rec, nominal, source = _recording(n, ("coupling", "gravity"))
    timings, verdicts = {}, {}
    for selection, search in (("conditional", None), ("shortlist", ShortlistSearch())):
        t0 = time.perf_counter()
        doc = Doctor(search=search).fit(rec, nominal)
        timings[selection] = time.perf_counter() - t0
        v = doc.diagnosis_.verdict
        verdicts[selection] = v if isinstance(v, str) else "+".join(v)
    rows.append(BenchRow("diagnosis", f"diagnose {rec.n_samples}-sample 4-marker paper-nominal "
                         f"recording, conditional selection (verdict {verdicts['conditional']})",
                         timings["conditional"], "s",
                         f"shortlist selection, same recording (verdict {verdicts['shortlist']})",
                         timings["shortlist"], target="<= 20 s",
                         note=f"truth coupling+gravity, generator {source}"))
    return rows
