"""The mismatch doctor: locate, explain, decide, model (docs/doctor.md).

:class:`Doctor` is an estimator in the scikit-learn style::

    doc = Doctor().fit(recording, arm)
    doc.diagnosis_.verdict          # 'gravity', ['gravity', 'friction'] or 'none'
    doc.diagnosis_.to_dict()        # the JSON of ``tendon-arm diagnose --json``
    doc.export("fitted_arm.yaml")   # an arm file with an ``effects:`` block
    doc.predict(tensions, stations) # markers of the accepted augmented model

What it does with a recording (time-ordered tensions and measured markers), and where:

1. ``samples``: the inputs are checked, a streamed session is cut to the settled half
   of every hold, whole pose groups are held out (a held-out pose was never seen in
   training, not even in another cycle) and the training rows drawn, the same for
   every candidate; ``noise``: the noise floor of the markers and of the load cells;
2. ``estimator``: the baseline (the arm file as given) is evaluated and its residual
   located (:mod:`..locate`);
3. ``search``: every candidate of the library (:mod:`..effects`) is fitted alone
   (``fitting``: bounded least squares on the ``problem``, an immutable ``fit_result``
   with ``intervals``) and judged (``rules``): its held-out RMS lower than the
   reference's by ``min_gain`` and explaining ``min_explained`` of its error above the
   noise floor, its information criterion down by more than ``ic_threshold``, every
   parameter plausible, and the reference missing by more than ``noise_factor`` times
   the floor in the first place.  Forward selection conditional on the current model
   (``score_test``) adds effects, with a second look (a beam, a backward pass, the
   refit of what is left when a rescaling of the arm file falls back within its
   tolerance); every fit and decision is kept in the
   ``registry``, one record per set of effects;
4. ``nuisance``: the chosen model is refitted with B and the tendon radii within the
   arm file's tolerance, and its intervals carry what that tolerance allows;
5. ``verdict``: rivals too close to call are reported as not identifiable, with the
   experiment that separates them; a final model that still misses is reported as
   partly explained, with what is left, where and what to record; ``report_rows``:
   the findings and the diagnosis as the JSON gives them.

``effect_rules`` holds every rule that depends on which effect it is; no other module
names an effect.  The doctor sees only the recording and the arm file it is given.
"""

from .estimator import Doctor, diagnose_file
from .fit_result import Fit
from .fitting import EffectFitter
from .intervals import Intervals, cluster_robust_intervals
from .noise import estimate_noise_floor, estimate_tension_noise
from .problem import FittingProblem
from .registry import FitRegistry, WorstGroups
from .report_rows import STATUSES, Diagnosis, Finding
from .rules import Decision, Rules, decide, judge
from .samples import DiagnosisError, settled_samples
from .search import ConditionalSearch, SearchContext, SearchOutcome, fit_single_candidates
from .settings import ARM_TOLERANCE, DoctorSettings, SearchStrategy

__all__ = [
    "ARM_TOLERANCE", "STATUSES", "ConditionalSearch", "Decision", "Diagnosis",
    "DiagnosisError", "Doctor", "DoctorSettings", "EffectFitter", "Finding", "Fit",
    "FitRegistry", "FittingProblem", "Intervals", "Rules", "SearchContext", "SearchOutcome",
    "SearchStrategy", "WorstGroups", "cluster_robust_intervals", "decide", "diagnose_file",
    "estimate_noise_floor", "estimate_tension_noise", "fit_single_candidates",
    "judge", "settled_samples",
]
