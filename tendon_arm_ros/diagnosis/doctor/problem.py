"""The fitting problem: how far an effects block's model misses the recording on given rows.

One :class:`FittingProblem` per diagnosis holds the recording, the arm file and the
model's warm start (the load fixed point and the friction state of the last
evaluation), which makes an evaluation cheap when the next one is close.  The warm
start makes results depend on the order of evaluations at the 1e-10 level, so only a
fit resets it (at each of its starts) and the score test (for each candidate).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from ...model.augmented import AugmentedModel
from ...model.factory import model_from_params
from ...model.params import ArmParams
from ...recordings import Recording
from ..effects import EFFECTS, Block, Parameter
from .effect_rules import with_reversal_dead_band

#: the worst share of the held-out pose groups, pooled: a model whose error there is above
#: ``concentrated_factor`` times the noise floor still leaves something to explain, even
#: when the whole held-out RMS is near the floor (a mismatch confined to part of a
#: recording, e.g. the moving samples between its holds, is not hidden by the rest)
WORST_GROUP_SHARE = 0.25


class FittingProblem:
    """Residuals of an effects block's augmented model against ``recording``.

    ``loss``: the fits' loss ('linear', or 'soft_l1' etc. for sessions with transients);
    a robust fit is scored robustly (the best 90 % of points).  ``reversal_dead_band``:
    N, given to every effect that reads reversals from the recorded tensions.
    """

    def __init__(self, recording: Recording, arm: ArmParams, *, loss: str = "linear",
                 reversal_dead_band: float = 0.0) -> None:
        self.recording = recording
        self.arm = arm
        self.loss = loss
        self.reversal_dead_band = reversal_dead_band
        self._warm: dict = {}
        self._baseline_ic: dict[tuple[int, int], float] = {}

    def reset_warm_start(self) -> None:
        """Evaluate the next model from scratch (a fit's start, a candidate's score)."""
        self._warm = {}

    # ------------------------------------------------------------ parameters
    def parameters(self, name: str) -> list[Parameter]:
        return EFFECTS[name].parameters(self.arm)

    def null_values(self, name: str) -> np.ndarray:
        return np.array([p.initial for p in self.parameters(name)])

    def needs_history(self, names: Sequence[str]) -> bool:
        """True when a model of ``names`` needs the samples in time order."""
        return any(EFFECTS[n].history for n in names) or self._arm_needs_history(self.arm)

    @staticmethod
    def _arm_needs_history(arm: ArmParams) -> bool:
        """True when the arm file's own effects (a play, a time offset) read the samples
        in time order: then every model on it does, whatever is fitted beside them."""
        return any(n in EFFECTS and EFFECTS[n].history for n in arm.effects)

    def parameter_slice(self, names: Sequence[str], name: str) -> slice:
        """Where ``name``'s parameters sit in the vector of a model of ``names``."""
        k = 0
        for n in names:
            m = len(self.parameters(n))
            if n == name:
                return slice(k, k + m)
            k += m
        raise KeyError(name)

    def alternatives(self, name: str) -> list[Block] | None:
        """A discrete effect's alternatives on this arm (None: continuous parameters)."""
        return EFFECTS[name].alternatives(self.arm)

    def block(self, names: Sequence[str], x: np.ndarray,
              choices: Mapping[str, Block] | None = None) -> Block:
        """The ``effects:`` block of a model of ``names`` with parameter vector ``x``;
        a discrete effect's entry is its alternative in ``choices``."""
        out, k = {}, 0
        for name in names:
            e = EFFECTS[name]
            if choices is not None and name in choices:
                out[e.name] = dict(choices[name])
                continue
            n = len(e.parameters(self.arm))
            out[e.name] = e.to_block(self.arm, x[k:k + n])
            k += n
        return with_reversal_dead_band(out, self.reversal_dead_band)

    # ------------------------------------------------------------ evaluation
    def predict(self, block: Block, rows: np.ndarray, history: bool,
                arm: ArmParams | None = None, smooth: bool = False) -> np.ndarray:
        """Markers (len(rows), K, 3) of the model of ``block`` on ``arm`` (the file's by
        default).  ``history``: evaluate the whole recording in time order (friction and
        backlash depend on it) and take ``rows``.  ``smooth``: a corrected reading below
        zero pulls instead of going slack (no kink where a tendon turns slack)."""
        arm = self.arm if arm is None else arm
        history = history or self._arm_needs_history(arm)
        model = AugmentedModel(arm, {**dict(arm.effects), **block}, self._warm) \
            if block or arm.effects else model_from_params(arm)
        if smooth and isinstance(model, AugmentedModel):
            model.clip_slack = False
        rec = self.recording
        inputs = rec.model_inputs(arm)  # displacements for a displacement-driven arm
        if inputs is rec.tensions and not isinstance(model, AugmentedModel):
            # the nominal model reads a load cell's reading below zero as slack; the
            # augmented model takes the readings (its load-cell effects explain them)
            inputs = np.maximum(inputs, 0.0)
        # the samples' times, for the effects that read them (a time offset)
        when = {"time": rec.time if history else rec.time[rows]} \
            if isinstance(model, AugmentedModel) else {}
        if history and isinstance(model, AugmentedModel):
            # the sequence in time order, the shape of the rows alone where it can be
            return model.markers(inputs, rec.marker_stations, rows=rows, **when)
        if history:
            return model.markers(inputs, rec.marker_stations, **when)[rows]
        return model.markers(inputs[rows], rec.marker_stations, **when)

    def residuals(self, block: Block, rows: np.ndarray, history: bool,
                  arm: ArmParams | None = None, smooth: bool = False) -> np.ndarray:
        """Flat residual (model - measured) on ``rows``, 0 where a marker was not seen."""
        r = self.predict(block, rows, history, arm, smooth) - self.recording.markers[rows]
        return np.where(np.isfinite(r), r, 0.0).reshape(-1)

    def rms(self, block: Block, rows: np.ndarray, history: bool,
            arm: ArmParams | None = None) -> float:
        """3-D RMS over the seen markers of ``rows`` (a robust fit: the best 90 %)."""
        r = self.predict(block, rows, history, arm) - self.recording.markers[rows]
        seen = np.all(np.isfinite(r), axis=2)
        if not seen.any():
            return math.nan
        e2 = np.sum(r[seen] ** 2, axis=1)
        if self.loss != "linear":
            e2 = np.sort(e2)[:max(1, int(0.9 * e2.size))]
        return float(np.sqrt(np.mean(e2)))

    def group_errors(self, block: Block, history: bool, arm: ArmParams | None,
                     rows: np.ndarray, groups: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per pose group of ``rows`` (``groups``: the group of every sample; in the order
        of ``np.unique``): the sum of squared 3-D marker errors and the markers seen."""
        r = self.predict(block, rows, history, arm) - self.recording.markers[rows]
        seen = np.all(np.isfinite(r), axis=2)
        e2 = np.where(seen, np.sum(np.where(np.isfinite(r), r, 0.0) ** 2, axis=2), 0.0).sum(1)
        n = seen.sum(axis=1)
        ids, which = np.unique(groups[rows], return_inverse=True)
        return (np.bincount(which, weights=e2, minlength=ids.size),
                np.bincount(which, weights=n, minlength=ids.size))

    def heldout_scores(self, block: Block, history: bool, arm: ArmParams | None,
                       rows: np.ndarray, groups: np.ndarray) -> tuple[float, np.ndarray]:
        """The 3-D RMS over the seen markers of ``rows`` (as :meth:`rms`) and the mean
        squared 3-D error of every pose group of them (NaN: a group with no marker seen;
        in the order of ``np.unique(groups[rows])``), from one evaluation when the loss is
        linear."""
        sse, cnt = self.group_errors(block, history, arm, rows, groups)
        group_mse = np.where(cnt > 0, sse / np.maximum(cnt, 1), np.nan)
        if self.loss != "linear":  # scored robustly: the best 90 % of the points
            return self.rms(block, rows, history, arm), group_mse
        total = float(cnt.sum())
        return (math.sqrt(float(sse.sum()) / total) if total > 0 else math.nan), group_mse

    def worst_groups_rms(self, block: Block, history: bool, arm: ArmParams | None,
                         rows: np.ndarray, groups: np.ndarray) -> float:
        """Pooled RMS of the worst ``WORST_GROUP_SHARE`` of the pose groups of ``rows``
        (``groups``: the group of every sample)."""
        sse, cnt = self.group_errors(block, history, arm, rows, groups)
        ok = cnt > 0
        if not ok.any():
            return math.nan
        order = np.argsort(-(sse[ok] / cnt[ok]))
        k = max(1, math.ceil(WORST_GROUP_SHARE * order.size))
        return float(np.sqrt(sse[ok][order[:k]].sum() / cnt[ok][order[:k]].sum()))

    # ------------------------------------------------------------ criterion
    def n_scalar(self, rows: np.ndarray) -> int:
        """Number of measured coordinates on ``rows``."""
        return int(np.sum(self.recording.visible()[rows])) * 3

    def baseline_ic(self, rows: np.ndarray) -> float:
        """The arm file's information criterion on ``rows`` (no parameters)."""
        key = (rows.size, int(rows.sum()))
        if key not in self._baseline_ic:
            r = self.residuals({}, rows, False)
            n = self.n_scalar(rows)
            self._baseline_ic[key] = n * math.log(max(float(r @ r), 1e-300) / n)
        return self._baseline_ic[key]
