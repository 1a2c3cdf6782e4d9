"""Gravity: the self-weight of the backbone and its spacers, in any direction.

The fit reads the direction on the whole sphere through one chart without a singular
point at the directions arms are mounted in (hanging, upright, lying): the stereographic
projection from an oblique pole ``GRAVITY_POLE`` (the cube diagonal (1, 1, 1)/sqrt(3) of
the base frame, 54.7 deg from +x, +y and +z: an arm tilted 35 deg above horizontal at an
azimuth of 45 deg), shifted and turned so that ``(0, 0)`` hangs along -z and, near it,
``(direction_u, direction_v)`` is the lean toward +x and +y in radians.  The chart is
conformal (a small change of the parameters moves the direction by the same angle
whatever its way), smooth everywhere but at the pole, which lies at infinity: upright is
(-2.73, -2.73), horizontal along +x (2.37, -1.37).  The report reads the direction as
angles (:func:`gravity_angles`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from ..params import ArmParams, ArmParamsError
from .base import Block, Effect, Getter, Key, Parameter, Truth, loguniform, per_section
from .terms import STANDARD_GRAVITY, Terms

#: the chart's one singular point (unreachable: at infinity of the parameters)
GRAVITY_POLE = np.array([1.0, 1.0, 1.0]) / math.sqrt(3.0)
_E1 = np.cross([0.0, 0.0, 1.0], GRAVITY_POLE)
_E1 /= np.linalg.norm(_E1)
_E2 = np.cross(GRAVITY_POLE, _E1)
_HANG = np.array([0.0, 0.0, -1.0])


def _project(d: np.ndarray) -> np.ndarray:
    """Stereographic coordinates of the unit vector ``d`` from the pole."""
    return np.array([d @ _E1, d @ _E2]) / (1.0 - d @ GRAVITY_POLE)


def _unproject(w: np.ndarray) -> np.ndarray:
    s = float(w @ w)
    return (2.0 * (w[0] * _E1 + w[1] * _E2) + (s - 1.0) * GRAVITY_POLE) / (s + 1.0)


_W_HANG = _project(_HANG)


def _chart_matrix() -> np.ndarray:
    """(2, 2) from (u, v) to the stereographic plane: at hanging, d(direction) /
    d(u, v) is the identity on the x and y components (the lean in radians)."""
    w = _W_HANG
    s = float(w @ w) + 1.0
    v = 2.0 * (w[0] * _E1 + w[1] * _E2) + (s - 2.0) * GRAVITY_POLE
    jac = np.stack([(2.0 * e + 2.0 * w[i] * GRAVITY_POLE) / s - v * 2.0 * w[i] / s ** 2
                    for i, e in enumerate((_E1, _E2))], axis=1)  # (3, 2); z row is 0
    return np.linalg.inv(jac[:2])


_CHART = _chart_matrix()


def gravity_direction(u: float, v: float) -> np.ndarray:
    """The unit direction of gravity in the base frame for chart coordinates ``(u, v)``
    (module docstring; (0, 0) hangs along -z, exactly)."""
    if u == 0.0 and v == 0.0:
        return _HANG.copy()
    return _unproject(_W_HANG + _CHART @ np.array([u, v], dtype=float))


def _direction_jacobian(u: float, v: float, step: float = 1e-6) -> np.ndarray:
    """(3, 2) d(direction) / d(u, v), central differences."""
    return np.stack([(gravity_direction(u + du, v + dv) - gravity_direction(u - du, v - dv))
                     / (2.0 * step) for du, dv in ((step, 0.0), (0.0, step))], axis=1)


def direction_chart(direction: np.ndarray) -> np.ndarray:
    """The chart coordinates ``(u, v)`` of a direction (any length, not the pole)."""
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    if d @ GRAVITY_POLE > 1.0 - 1e-12:
        raise ValueError("the chart's pole (1, 1, 1)/sqrt(3) has no coordinates")
    return np.linalg.solve(_CHART, _project(d) - _W_HANG)


def gravity_vector(u: float, v: float) -> np.ndarray:
    """Gravity in the base frame (m/s^2) for chart coordinates ``(u, v)``."""
    return STANDARD_GRAVITY * gravity_direction(u, v)


def gravity_angles(direction: np.ndarray) -> tuple[float, float]:
    """A gravity direction as angles a person reads, in degrees: the tilt from the
    arm's hanging axis, -z of the base (0 hanging, 90 lying, 180 upright), and the
    azimuth of the lean from +x toward +y, in (-180, 180] (0 when hanging or upright)."""
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    tilt = math.degrees(math.acos(min(1.0, max(-1.0, -float(d[2])))))
    az = math.degrees(math.atan2(float(d[1]), float(d[0]))) \
        if math.hypot(d[0], d[1]) > 1e-12 else 0.0
    return tilt, (180.0 if az == -180.0 else az)


def _wrap(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


SEPARATE_FROM_TIP_LOAD = (
    "a marker in the middle of the tip section (3_50) and poses that bend the tip section "
    "both ways: a distributed weight curves the tip section quadratically along its arc, a "
    "point load linearly")


class Gravity(Effect):
    load = True
    name = "gravity"
    short = "self-weight of backbone and spacers"
    keys = (
        Key("vector", 3, "m/s^2", "gravity in tendon_arm_base (default: hanging, -z)"),
        Key("linear_density", "n", "kg/m", "mass per metre of undeformed backbone"),
        Key("spacer_mass", "n", "kg", "mass of each spacer disc"),
        Key("spacers_per_section", "n", "1", "spacers at fractions k/n, k = 1..n"))
    summary = ("self-weight of the sections (kg/m) in an unknown direction (hanging, "
               "upright, lying or anything between)")
    signature = ("the residual points along one world direction, is present at zero tension "
                 "when the arm is not hanging plumb, and grows with the horizontal reach of "
                 "the distal mass")
    assumption = "assumption 5: no gravity"
    separates = MappingProxyType({
        "tip_load": SEPARATE_FROM_TIP_LOAD,
        "stiffness": (
            "poses with the arm bent sideways and back (plane sweeps): a hanging "
            "arm's weight acts like extra stiffness but depends on where the mass is "
            "in the world, not on the curvature alone"),
    })
    headline = "linear density {linear_density} kg/m, gravity direction {direction}"
    prover_group, prover_rank = "loads", 0

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        out = {"vector": get("vector", [0.0, 0.0, -STANDARD_GRAVITY], scalar_ok=False),
               "linear_density": get("linear_density", np.zeros(n), nonnegative=True),
               "spacer_mass": get("spacer_mass", np.zeros(n), nonnegative=True)}
        sp = get("spacers_per_section", np.zeros(n), nonnegative=True)
        for i, c in enumerate(sp):
            if c != round(c):
                raise ArmParamsError(f"{where}.spacers_per_section[{i}]: must be a whole "
                                     f"number, got {float(c)!r}")
        if np.any((out["spacer_mass"] > 0) & (sp == 0)):
            raise ArmParamsError(f"{where}.spacers_per_section: required (> 0) where "
                                 "spacer_mass is given")
        out["spacers_per_section"] = sp.astype(int)
        return out

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        terms.gravity = values["vector"]
        terms.linear_density = values["linear_density"]
        terms.spacer_mass = values["spacer_mass"]
        terms.spacers_per_section = values["spacers_per_section"]

    # ------------------------------------------------------------------ fit
    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return [*per_section(arm, "linear_density", "kg/m", 0.0, (0.0, 2.0), (0.0, 1.0), 0.05),
                Parameter("direction_u", "1", 0.0, (-30.0, 30.0), (-30.0, 30.0), 0.3),
                Parameter("direction_v", "1", 0.0, (-30.0, 30.0), (-30.0, 30.0), 0.3)]

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        n = arm.n_sections
        return {"vector": gravity_vector(x[n], x[n + 1]).tolist(),
                "linear_density": [float(v) for v in x[:n]]}

    def starts(self, arm: ArmParams, x0: np.ndarray,
               direction: np.ndarray | None) -> list[np.ndarray] | None:
        """Several starts: gravity along the residual's world direction (when it has
        one), then hanging, upright and lying along +-x and +-y of the base; a start
        within 30 deg of an earlier one is left out.  Every section at 0.02 kg/m."""
        n = arm.n_sections
        targets = [] if direction is None or not np.any(direction) else \
            [np.asarray(direction, dtype=float)]
        targets += [np.array(d, dtype=float) for d in
                    ((0, 0, -1), (0, 0, 1), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0))]
        out: list[np.ndarray] = []
        kept: list[np.ndarray] = []
        for d in targets:
            d = d / np.linalg.norm(d)
            if any(d @ k > math.cos(math.radians(30.0)) for k in kept) \
                    or d @ GRAVITY_POLE > 0.999:
                continue
            z = x0.copy()
            z[:n] = 0.02
            z[n:n + 2] = np.clip(direction_chart(d), -30.0, 30.0)
            kept.append(d)
            out.append(z)
        return out

    def describe_fields(self, arm: ArmParams, entry: Block) -> dict[str, str]:
        g = np.asarray(entry["vector"])
        unit = g / np.linalg.norm(g)
        tilt, az = gravity_angles(g)
        listed = "[" + ", ".join(f"{float(u):.3g}" for u in unit) + "]"
        return {"direction": f"{listed} ({tilt:.1f} deg from hanging, azimuth {az:.0f} deg)"}

    def readable(self, parameters: dict[str, float], intervals: dict[str, list[float]],
                 corr: np.ndarray | None, z: float
                 ) -> tuple[dict[str, float], dict[str, list[float]]]:
        """``direction_u``/``direction_v`` (chart coordinates, unreadable) become
        ``tilt_deg`` in [0, 180] (from hanging along -z; 180 upright) and ``azimuth_deg``
        in (-180, 180], with intervals by the delta method that respect those ranges: a
        tilt interval reaching 0 or 180 leaves the azimuth undetermined ([-180, 180]); an
        azimuth interval through +-180 is written with lo > hi.  Without the chart's
        parameters (already read, or no gravity) it returns its inputs."""
        if "direction_u" not in parameters:
            return parameters, intervals
        u, v = parameters["direction_u"], parameters["direction_v"]
        hu = 0.5 * (intervals["direction_u"][1] - intervals["direction_u"][0]) / z
        hv = 0.5 * (intervals["direction_v"][1] - intervals["direction_v"][0]) / z
        names = list(parameters)
        rho = 0.0
        if corr is not None and corr.shape[0] == len(names):
            rho = float(corr[names.index("direction_u"), names.index("direction_v")])
        cov = np.array([[hu * hu, rho * hu * hv], [rho * hu * hv, hv * hv]])
        d = gravity_direction(u, v)
        tilt, az = gravity_angles(d)
        undetermined = [-180.0, 180.0]
        if not np.all(np.isfinite(cov)):
            tilt_iv, az_iv = [0.0, 180.0], undetermined
        else:
            J = _direction_jacobian(u, v)
            # the direction's angular radius: the widest spread on the sphere
            spread = J @ cov @ J.T
            radius = math.degrees(z * math.sqrt(max(float(np.linalg.eigvalsh(spread)[-1]),
                                                    0.0)))
            sin_t = math.hypot(d[0], d[1])
            if tilt - radius <= 0.0 or tilt + radius >= 180.0 or sin_t < 1e-9:
                # the interval reaches hanging or upright: the tilt is read as the
                # distance from there, and the azimuth is undetermined
                tilt_iv = [max(0.0, tilt - radius), min(180.0, tilt + radius)]
                az_iv = undetermined
            else:
                g_tilt = np.degrees(J[2] / sin_t)  # d tilt = d(d_z) / sin(tilt)
                g_az = np.degrees((d[0] * J[1] - d[1] * J[0]) / sin_t ** 2)
                h_tilt = z * math.sqrt(max(float(g_tilt @ cov @ g_tilt), 0.0))
                h_az = z * math.sqrt(max(float(g_az @ cov @ g_az), 0.0))
                tilt_iv = [max(0.0, tilt - h_tilt), min(180.0, tilt + h_tilt)]
                az_iv = undetermined if h_az >= 180.0 else \
                    [_wrap(az - h_az), _wrap(az + h_az)]
        params, ints = {}, {}
        for k, val in parameters.items():
            if k == "direction_u":
                params["tilt_deg"], ints["tilt_deg"] = tilt, tilt_iv
                params["azimuth_deg"], ints["azimuth_deg"] = az, az_iv
            elif k != "direction_v":
                params[k], ints[k] = val, intervals[k]
        return params, ints

    # ------------------------------------------------------------------ proof
    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        """A direction on the whole sphere: hanging (30 %), upright (15 %), lying at a
        random azimuth (20 %), else uniform on the sphere; a density from barely
        visible to clearly so."""
        n = arm.n_sections
        kind = rng.random()
        if kind < 0.30:
            tilt, az = 0.0, 0.0
        elif kind < 0.45:
            tilt, az = 180.0, 0.0
        elif kind < 0.65:
            tilt, az = 90.0, rng.uniform(-180.0, 180.0)
        else:
            tilt = math.degrees(math.acos(rng.uniform(-1.0, 1.0)))
            az = rng.uniform(-180.0, 180.0)
        t, a = np.radians(tilt), np.radians(az)
        g = STANDARD_GRAVITY * np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a),
                                         -np.cos(t)])
        rho = loguniform(rng, 0.004, 0.08) * np.array([1.0, 0.7, 0.4])[:n] \
            * rng.uniform(0.8, 1.2, n)
        truth.block["gravity"] = {"vector": g.tolist(), "linear_density": rho.tolist()}
        truth.recover.update({f"linear_density_{i + 1}": float(rho[i]) for i in range(n)})
        truth.recover["tilt_deg"] = float(tilt)
        if 0.0 < tilt < 180.0:
            truth.recover["azimuth_deg"] = float(az)


EFFECT = Gravity()
