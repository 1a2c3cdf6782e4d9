"""Every rule of the doctor that depends on which effect it is, one small function each.

The rest of the package never names an effect: where a step treats some effects apart
(a start value, a dead band, a kink at a slack tendon, a rescaling of the arm file, a
readable form of the fitted numbers), it asks one of these functions.  Each docstring
ends with the attribute of an effect's definition it would become, so that the effect
library can take the rule over and this module shrink to a lookup.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ...calibration.uncertainty import Z95
from ...model.params import ArmParams
from ..effects import Block


def is_load(name: str) -> bool:
    """A load whose shape the model iterates to a fixed point (the arm's weight, a tip
    load): the slowest to evaluate, so the old shortlist search fitted these on a lighter
    row subset.  Would become ``Effect.iterates_a_load: bool``."""
    return name in ("gravity", "tip_load")


def kinks_at_slack(names: Sequence[str]) -> bool:
    """True when ``names`` holds an effect that shifts the load cells' readings, so a
    fitted value can turn a tendon slack or taut: the clipped model then has kinks (local
    minima; a one-sided slope that pins a direction the bending cannot see), and the
    doctor also fits and takes the intervals on the smooth model (a corrected reading
    below zero pulls).  Would become ``Effect.shifts_readings_through_zero: bool``."""
    return "load_cell_bias" in names


def corrected_readings(block: Block, tensions: np.ndarray) -> np.ndarray:
    """The tensions the load-cell effects of ``block`` read from the recorded ones,
    ``(reported - bias) / gain``.  Would become ``Effect.correct_readings(block, t)``,
    applied in turn by every effect that has it."""
    bias = np.asarray(block.get("load_cell_bias", {}).get("bias", 0.0), dtype=float)
    gain = np.asarray(block.get("load_cell_gain", {}).get("gain", 1.0), dtype=float)
    return (tensions - bias) / gain


def with_reversal_dead_band(block: Block, dead_band: float) -> Block:
    """``block`` with the doctor's dead band (N) on every effect that reads a tendon's
    direction of motion from its recorded tension: a change smaller than the load cells'
    noise is no reversal.  Would become ``Effect.reads_reversals: bool`` (the block key
    ``dead_band``)."""
    if "friction" in block and dead_band > 0:
        block["friction"]["dead_band"] = dead_band
    return block


def rescales_the_arm_file(name: str) -> bool:
    """An effect that rescales what the arm file states within its tolerance (B, the
    tendon radii; a load cell's gain trades against its tendon's radius): a fit whose
    every scale is within that tolerance of 1 is the file's own uncertainty, not missing
    physics.  Would become ``Effect.rescales_the_arm_file: bool``."""
    return name in ("stiffness", "routing_radius", "load_cell_gain")


#: the arm file's quantities the final fit calibrates within their tolerance: B of every
#: section and the radius of every tendon
NUISANCE_KINDS = ("B", "r")


def nuisances_beside(names: Sequence[str]) -> list[str]:
    """The nuisance kinds (``NUISANCE_KINDS``) to calibrate beside a model of ``names``:
    those one of its effects fits already (a stiffness scale is B; a radius scale is r)
    are left out.  Would become ``Effect.fits_nuisance: str | None``."""
    fitted = {"stiffness": "B", "routing_radius": "r"}
    taken = {fitted[n] for n in names if n in fitted}
    return [kind for kind in NUISANCE_KINDS if kind not in taken]


def start_values(name: str, arm: ArmParams, null_values: np.ndarray,
                 world_offset: np.ndarray | None) -> list[np.ndarray] | None:
    """Starting values for a load, from the unit world offset of the residual
    (``world_offset``; None when the residual shows none): the weight of a hanging arm
    leaning along it, a small tip force along it.  None: start from ``null_values``.
    Would become ``Effect.start(arm, null_values, world_offset)``."""
    offset = world_offset is not None
    direction = world_offset if offset else np.array([0.0, 0.0, -1.0])
    if name == "gravity":
        n = arm.n_sections
        z = null_values.copy()
        z[:n] = 0.02
        if direction[2] < -0.05:
            z[n], z[n + 1] = -direction[0] / direction[2], -direction[1] / direction[2]
        else:  # (nearly) horizontal or upward residual: a lying arm
            h = np.hypot(direction[0], direction[1]) or 1.0
            z[n], z[n + 1] = 10 * direction[0] / h, 10 * direction[1] / h
        return [z]
    if name == "tip_load" and offset:
        z = null_values.copy()
        z[:3] = 0.02 * direction
        return [z]
    return None


def readable_parameters(names: Sequence[str], parameters: dict[str, float],
                        intervals: dict[str, list[float]], correlation: np.ndarray | None
                        ) -> tuple[dict[str, float], dict[str, list[float]]]:
    """The fitted parameters and their intervals as the report gives them: a gravity
    direction as a tilt and an azimuth in degrees (:func:`readable_gravity`), every other
    parameter as fitted.  Would become ``Effect.readable(parameters, intervals,
    correlation)``."""
    if "gravity" in names and parameters:
        return readable_gravity(parameters, intervals, correlation)
    return parameters, intervals


def gravity_angles(tilt_x: float, tilt_y: float) -> tuple[float, float]:
    """Gravity direction ``(tilt_x, tilt_y, -1)`` as angles a person reads: the tilt
    from -z (0 hanging plumb, 90 lying) and the azimuth of the lean from +x toward +y,
    in degrees (-180, 180]."""
    return (math.degrees(math.atan(math.hypot(tilt_x, tilt_y))),
            math.degrees(math.atan2(tilt_y, tilt_x)))


def readable_gravity(parameters: dict[str, float], intervals: dict[str, list[float]],
                     correlation: np.ndarray | None
                     ) -> tuple[dict[str, float], dict[str, list[float]]]:
    """The fit's ``tilt_x``/``tilt_y`` (a projection, unreadable with its interval)
    replaced by ``tilt_deg`` in [0, 180] and ``azimuth_deg`` in (-180, 180], with 95 %
    intervals by the delta method that respect those ranges: a tilt interval reaching 0
    leaves the azimuth undetermined ([-180, 180]); an azimuth interval through +-180 is
    written with lo > hi.  ``correlation``: of the parameters, in their order."""
    if "tilt_x" not in parameters:
        return parameters, intervals
    tx, ty = parameters["tilt_x"], parameters["tilt_y"]
    hx = 0.5 * (intervals["tilt_x"][1] - intervals["tilt_x"][0]) / Z95
    hy = 0.5 * (intervals["tilt_y"][1] - intervals["tilt_y"][0]) / Z95
    names = list(parameters)
    rho_xy = 0.0
    if correlation is not None and correlation.shape[0] == len(names):
        rho_xy = float(correlation[names.index("tilt_x"), names.index("tilt_y")])
    cov = np.array([[hx * hx, rho_xy * hx * hy], [rho_xy * hx * hy, hy * hy]])
    tilt, az = gravity_angles(tx, ty)
    rho = math.hypot(tx, ty)
    if rho > 1e-9 and np.all(np.isfinite(cov)):
        g_tilt = np.array([tx, ty]) / (rho * (1.0 + rho * rho))
        g_az = np.array([-ty, tx]) / (rho * rho)
        h_tilt = math.degrees(Z95 * math.sqrt(max(float(g_tilt @ cov @ g_tilt), 0.0)))
        h_az = math.degrees(Z95 * math.sqrt(max(float(g_az @ cov @ g_az), 0.0)))
    else:
        h_tilt = math.degrees(math.atan(Z95 * math.sqrt(max(hx * hx + hy * hy, 0.0)))) \
            if np.all(np.isfinite(cov)) else 180.0
        h_az = math.inf
    tilt_iv = [max(0.0, tilt - h_tilt), min(180.0, tilt + h_tilt)]
    if tilt_iv[0] <= 0.0 or not math.isfinite(h_az) or h_az >= 180.0:
        az_iv = [-180.0, 180.0]
    else:
        def wrap(a: float) -> float:
            return (a + 180.0) % 360.0 - 180.0
        az_iv = [wrap(az - h_az), wrap(az + h_az)]
    params, ints = {}, {}
    for k, v in parameters.items():
        if k == "tilt_x":
            params["tilt_deg"], ints["tilt_deg"] = tilt, tilt_iv
            params["azimuth_deg"], ints["azimuth_deg"] = az, az_iv
        elif k != "tilt_y":
            params[k], ints[k] = v, intervals[k]
    return params, ints
