"""Gravity: the self-weight of the backbone and its spacers.

The fit reads the direction as the tilt of the base, ``(tilt_x, tilt_y, -1)``
normalised (a hanging arm: 0, 0); the report turns it into angles a person reads.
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


def gravity_vector(tilt_x: float, tilt_y: float) -> np.ndarray:
    """Gravity in the base frame from the tilt of the base: the direction
    ``(tilt_x, tilt_y, -1)`` normalised, times g (hanging arm: 0, 0)."""
    d = np.array([tilt_x, tilt_y, -1.0])
    return STANDARD_GRAVITY * d / np.linalg.norm(d)


def gravity_angles(tilt_x: float, tilt_y: float) -> tuple[float, float]:
    """Gravity direction ``(tilt_x, tilt_y, -1)`` as angles a person reads: the tilt
    from -z (0 hanging plumb, 90 lying) and the azimuth of the lean from +x toward +y,
    in degrees (-180, 180]."""
    return (math.degrees(math.atan(math.hypot(tilt_x, tilt_y))),
            math.degrees(math.atan2(tilt_y, tilt_x)))


SEPARATE_FROM_TIP_LOAD = (
    "a marker in the middle of the tip section (3_50) and poses that bend the tip section "
    "both ways: a distributed weight curves the tip section quadratically along its arc, a "
    "point load linearly")


class Gravity(Effect):
    name = "gravity"
    short = "self-weight of backbone and spacers"
    keys = (
        Key("vector", 3, "m/s^2", "gravity in tendon_arm_base (default: hanging, -z)"),
        Key("linear_density", "n", "kg/m", "mass per metre of undeformed backbone"),
        Key("spacer_mass", "n", "kg", "mass of each spacer disc"),
        Key("spacers_per_section", "n", "1", "spacers at fractions k/n, k = 1..n"))
    summary = "self-weight of the sections (kg/m) in an unknown direction (tilt of the base)"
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
                Parameter("tilt_x", "1", 0.0, (-30.0, 30.0), (-30.0, 30.0), 0.3),
                Parameter("tilt_y", "1", 0.0, (-30.0, 30.0), (-30.0, 30.0), 0.3)]

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        n = arm.n_sections
        return {"vector": gravity_vector(x[n], x[n + 1]).tolist(),
                "linear_density": [float(v) for v in x[:n]]}

    def starts(self, arm: ArmParams, x0: np.ndarray,
               direction: np.ndarray | None) -> list[np.ndarray] | None:
        # from a hanging arm, or from the common world offset the residual shows
        direction = np.array([0.0, 0.0, -1.0]) if direction is None else direction
        n = arm.n_sections
        z = x0.copy()
        z[:n] = 0.02
        if direction[2] < -0.05:
            z[n], z[n + 1] = -direction[0] / direction[2], -direction[1] / direction[2]
        else:  # (nearly) horizontal or upward residual: a lying arm
            h = np.hypot(direction[0], direction[1]) or 1.0
            z[n], z[n + 1] = 10 * direction[0] / h, 10 * direction[1] / h
        return [z]

    def describe_fields(self, arm: ArmParams, entry: Block) -> dict[str, str]:
        g = np.asarray(entry["vector"])
        unit = g / np.linalg.norm(g)
        tilt = np.degrees(np.arccos(np.clip(-g[2] / np.linalg.norm(g), -1, 1)))
        listed = "[" + ", ".join(f"{float(u):.3g}" for u in unit) + "]"
        return {"direction": f"{listed} ({tilt:.1f} deg from -z)"}

    def readable(self, parameters: dict[str, float], intervals: dict[str, list[float]],
                 corr: np.ndarray | None, z: float
                 ) -> tuple[dict[str, float], dict[str, list[float]]]:
        """``tilt_x``/``tilt_y`` (a projection, unreadable with its interval) become
        ``tilt_deg`` in [0, 180] and ``azimuth_deg`` in (-180, 180], with intervals by the
        delta method that respect those ranges: a tilt interval reaching 0 leaves the
        azimuth undetermined ([-180, 180]); an azimuth interval through +-180 is written
        with lo > hi."""
        if "tilt_x" not in parameters:
            return parameters, intervals
        tx, ty = parameters["tilt_x"], parameters["tilt_y"]
        hx = 0.5 * (intervals["tilt_x"][1] - intervals["tilt_x"][0]) / z
        hy = 0.5 * (intervals["tilt_y"][1] - intervals["tilt_y"][0]) / z
        names = list(parameters)
        rho_xy = 0.0
        if corr is not None and corr.shape[0] == len(names):
            rho_xy = float(corr[names.index("tilt_x"), names.index("tilt_y")])
        cov = np.array([[hx * hx, rho_xy * hx * hy], [rho_xy * hx * hy, hy * hy]])
        tilt, az = gravity_angles(tx, ty)
        rho = math.hypot(tx, ty)
        if rho > 1e-9 and np.all(np.isfinite(cov)):
            g_tilt = np.array([tx, ty]) / (rho * (1.0 + rho * rho))
            g_az = np.array([-ty, tx]) / (rho * rho)
            h_tilt = math.degrees(z * math.sqrt(max(float(g_tilt @ cov @ g_tilt), 0.0)))
            h_az = math.degrees(z * math.sqrt(max(float(g_az @ cov @ g_az), 0.0)))
        else:
            h_tilt = math.degrees(math.atan(z * math.sqrt(max(hx * hx + hy * hy, 0.0)))) \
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

    # ------------------------------------------------------------------ proof
    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        n = arm.n_sections
        if rng.random() < 0.5:
            tilt = 0.0
            az = 0.0
        else:
            tilt = rng.uniform(10.0, 80.0)
            az = rng.uniform(-180.0, 180.0)
        t, a = np.radians(tilt), np.radians(az)
        g = STANDARD_GRAVITY * np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a),
                                         -np.cos(t)])
        rho = loguniform(rng, 0.004, 0.08) * np.array([1.0, 0.7, 0.4])[:n] \
            * rng.uniform(0.8, 1.2, n)
        truth.block["gravity"] = {"vector": g.tolist(), "linear_density": rho.tolist()}
        truth.recover.update({f"linear_density_{i + 1}": float(rho[i]) for i in range(n)})
        truth.recover["tilt_deg"] = float(tilt)
        if tilt > 0:
            truth.recover["azimuth_deg"] = float(az)


EFFECT = Gravity()
