"""The prover's default run as a benchmark: the doctor's selection conditional on the
current model against the older shortlist selection, on the same planned trials in the
same run (opt-in: ``tendon-arm bench --section prove``, two full prover runs)."""

from __future__ import annotations

from .common import BenchRow


def run(quick: bool = False) -> list[BenchRow]:
    from ..diagnosis.prove import plan_trials, prove
    from .shortlist_search import ShortlistSearch

    n = 20 if quick else 160
    rows: list[BenchRow] = []
    results = {}
    for selection, search in (("conditional", None), ("shortlist", ShortlistSearch())):
        report = prove(specs=plan_trials(n, 0, search), jobs=2)
        results[selection] = (report.seconds, report.summary())
    (t_new, s_new), (t_old, s_old) = results["conditional"], results["shortlist"]
    rows.append(BenchRow("prove", f"default prove run, {n} trials, conditional selection",
                         t_new, "s", "shortlist selection, same trials", t_old,
                         target="<= 1200 s", note="2 jobs"))
    rows.append(BenchRow("prove", "top-1 accuracy, conditional selection",
                         s_new["top1_accuracy"], "fraction", "shortlist selection",
                         s_old["top1_accuracy"], target=">= 0.90", note="ratio = old / new"))
    rows.append(BenchRow("prove", "two-effect accuracy, conditional selection",
                         s_new["two_effect_accuracy"], "fraction", "shortlist selection",
                         s_old["two_effect_accuracy"], target=">= 0.85", note="ratio = old / new"))
    return rows
