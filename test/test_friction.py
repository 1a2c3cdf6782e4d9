"""Friction magnitude: the Cosserat rod (physics/) and the augmented model's capstan
against the independent friction solutions (``cosserat_golden_friction.json``) and
against the closed-form capstan of one tendon that runs straight, then bends.

The golden file's convention: tension along a tendon path ``tau(s) = T0 exp(-d mu
phi(s))``, ``T0`` the base (load-cell) tension, ``phi`` the accumulated turning angle
of the path, ``d = +1`` pulled in, ``-1`` paid out, given per tendon.  Without
friction the same tensions miss the golden shapes by 0.7 to 3.4 mm, so the
tolerances below (5e-8 m for the rod, 1e-5 m for the augmented model) see a wrong
coefficient, a wrong sign or a wrong wrap angle long before they see rounding.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from tendon_arm_ros.model.arm_file import load_arm
from tendon_arm_ros.model.augmented import AugmentedModel
from tendon_arm_ros.physics import PhysicsParams, solve

REPO = Path(__file__).resolve().parents[1]
ROD_TOLERANCE_M = 5e-8  # the rod's golden tolerance (test_physics.py); measured 1.3e-9 m
# The augmented model chains constant-curvature sub-arcs whose tension is the capstan
# factor at the sub-arc's midpoint: a midpoint rule, error O(1/sub_arcs^2).  Measured
# worst case 5.7e-6 m at its default 8 sub-arcs, 9.0e-8 m at 64 (16x finer: 63x smaller).
AUGMENTED_TOLERANCE_M = 1e-5
AUGMENTED_FINE_SUB_ARCS = 64
AUGMENTED_FINE_TOLERANCE_M = 2e-7


@pytest.fixture(scope="module")
def arm():
    return load_arm(REPO / "config" / "arm.yaml")


@pytest.fixture(scope="module")
def cases(shared_data):
    data = json.loads((shared_data / "cosserat_golden_friction.json").read_text())
    assert "d = +1 for a tendon being pulled in" in data["conventions"]
    assert len(data["cases"]) == 8
    return data["cases"]


def _rod(arm, tensions, mu, direction, moment_law="compressed"):
    physics = PhysicsParams.from_dict({"friction": {"coefficient": mu},
                                       "constitutive": {"moment_law": moment_law}},
                                      source="test")
    shape = solve(arm, np.ravel(tensions), physics=physics,
                  friction_direction=np.ravel(direction))
    assert shape.converged, shape.message
    return shape


def _augmented_section_ends(arm, tensions, mu, direction, sub_arcs=None):
    """Section end positions (n, 3) and rotations (n, 3, 3) of the augmented model with
    each tendon's pull direction set by its history: the samples before move every
    tension against ``direction`` by a factor of 3 (more than the stick band's
    exp(2 mu Theta), so the tendon slides), so the case's sample rises where d = +1."""
    effects = {"friction": {"coefficient": mu}}
    if sub_arcs is not None:
        effects["numerics"] = {"sub_arcs": sub_arcs}
    model = AugmentedModel(arm.with_variant("consistent"), effects)
    t = np.ravel(tensions)
    d = np.ravel(direction)
    far = np.where(d > 0, t / 3.0, 3.0 * t)
    bb = model.backbone(np.stack([t, far, t]), stations=[1.0])
    return bb.position[-1, 1:], bb.rotation[-1, 1:]


def test_rod_friction_matches_the_golden_cases(arm, cases):
    worst = {}
    for case in cases:
        fx = case["effects"]
        shape = _rod(arm, case["tensions"], fx["mu"], fx["direction"])
        err = float(np.abs(shape.section_end_positions
                           - np.array(case["section_end_positions"])).max())
        worst[case["case"]] = max(worst.get(case["case"], 0.0), err)
    assert set(worst) == {"friction_in_mu0.1", "friction_out_mu0.1",
                          "friction_in_mu0.25", "friction_out_mu0.25"}
    assert max(worst.values()) <= ROD_TOLERANCE_M, worst


@pytest.mark.parametrize("wrong", ["no friction", "doubled mu", "flipped direction"])
def test_golden_friction_cases_tell_a_wrong_capstan_apart(arm, cases, wrong):
    """The golden comparison bites: a rod without friction, with twice the coefficient or
    with the pull direction reversed misses every case by far more than the tolerance."""
    for case in cases:
        fx = case["effects"]
        mu, d = fx["mu"], np.ravel(fx["direction"])
        if wrong == "no friction":
            mu = 0.0
        elif wrong == "doubled mu":
            mu = 2.0 * mu
        else:
            d = -d
        shape = _rod(arm, case["tensions"], mu, d)
        err = np.abs(shape.section_end_positions - np.array(case["section_end_positions"]))
        assert err.max() > 100 * ROD_TOLERANCE_M, (case["case"], err.max())


def test_augmented_friction_matches_the_golden_cases(arm, cases):
    worst, worst_fine = 0.0, 0.0
    for case in cases:
        fx = case["effects"]
        ref = np.array(case["section_end_positions"])
        ends, _ = _augmented_section_ends(arm, case["tensions"], fx["mu"], fx["direction"])
        worst = max(worst, float(np.abs(ends - ref).max()))
        ends, _ = _augmented_section_ends(arm, case["tensions"], fx["mu"], fx["direction"],
                                          sub_arcs=AUGMENTED_FINE_SUB_ARCS)
        worst_fine = max(worst_fine, float(np.abs(ends - ref).max()))
    assert worst <= AUGMENTED_TOLERANCE_M
    # the remaining difference is the sub-arc discretisation: it converges to the golden
    assert worst_fine <= AUGMENTED_FINE_TOLERANCE_M


# ---------------------------------------------------------------- closed-form capstan
# Tendon (3, 1) at T0 runs straight through the base and mid sections, then bends the
# tip section.  The mid section's own tendons cancel its moment there (and so, rotated
# by beta, in the base section too): both stay exactly straight, nothing wraps, and the
# tension arrives at the tip section as T0.  There, without external loads, the
# curvature is the tendon couple over EI: per undeformed arc s,
#     phi'(s) = c(s) r tau(s) / EI,   tau = T0 exp(-d mu phi),
# with c = 1 for the textbook moment law and c = 1 - tau / EA (EA = 3 K L) for the
# compressed one.  With x = exp(d mu phi), b = T0 / EA (0 for textbook) this separates:
#     s(phi) = (x - 1 + b ln((x - b) / (1 - b))) / (a d mu),   a = r T0 / EI,
# the capstan T(L) = T0 exp(-d mu phi(L)) along the bend.
CAPSTAN_T0 = 100.0


def _straight_then_bent(arm) -> np.ndarray:
    r_mid, r_tip = arm.tendon_radii[1, 0], arm.tendon_radii[2, 0]
    psi = -arm.joint_offsets[2]  # tendon (3, 1) in the mid section's frame
    couple = -r_tip * CAPSTAN_T0 * np.array([np.cos(psi), np.sin(psi)])
    pattern = r_mid * np.array([[np.cos(a), np.sin(a)] for a in (2 * np.pi / 3,
                                                                 4 * np.pi / 3)]).T
    t22, t23 = np.linalg.solve(pattern, couple)
    assert t22 > 0 and t23 > 0
    t = np.zeros(9)
    t[4], t[5], t[6] = t22, t23, CAPSTAN_T0
    return t


def _closed_form_bend(arm, mu: float, d: int, moment_law: str) -> float:
    ei, length = arm.bending_stiffness[2], arm.lengths[2]
    ea = 3.0 * arm.axial_stiffness[2] * length
    a = arm.tendon_radii[2, 0] * CAPSTAN_T0 / ei
    b = CAPSTAN_T0 / ea if moment_law == "compressed" else 0.0

    def arc(phi: float) -> float:
        x = np.exp(d * mu * phi)
        return (x - 1.0 + b * np.log((x - b) / (1.0 - b))) / (a * d * mu)

    return brentq(lambda p: arc(p) - length, 0.0, 3.0, xtol=1e-15)


def _tangent_angle(r0: np.ndarray, r1: np.ndarray) -> float:
    return float(np.arccos(np.clip(r0[:, 2] @ r1[:, 2], -1.0, 1.0)))


@pytest.mark.parametrize("moment_law", ["compressed", "textbook"])
@pytest.mark.parametrize("mu", [0.25, 0.5])
@pytest.mark.parametrize("d", [1, -1])
def test_rod_is_the_closed_form_capstan(arm, moment_law, mu, d):
    t = _straight_then_bent(arm)
    # per tendon: the others (straight, never wrapped) are given the opposite direction
    direction = np.full(9, -d)
    direction[6] = d
    shape = _rod(arm, t, mu, direction, moment_law)
    phi = _closed_form_bend(arm, mu, d, moment_law)
    without = _closed_form_bend(arm, 1e-12, d, moment_law)
    assert abs(phi - without) > 0.02  # friction changes the bend by 0.03 to 0.14 rad
    wrap = shape.wrap_angle
    assert np.abs(wrap[shape.section <= 1]).max() < 1e-12  # straight: no wrap, no loss
    # measured <= 2e-10 rad (the RK4 step error, largest for the textbook law at mu 0.5)
    assert wrap[-1] == pytest.approx(phi, abs=1e-9)
    ends = shape.section_end_rotations
    assert _tangent_angle(np.eye(3), ends[1]) < 1e-12
    assert _tangent_angle(ends[1], ends[2]) == pytest.approx(phi, abs=1e-9)


@pytest.mark.parametrize("d", [1, -1])
def test_augmented_model_is_the_closed_form_capstan(arm, d):
    """The augmented model reads the compressed moment law (eq. (6) shortens each
    sub-arc): within its midpoint-rule error of the closed form, measured 4.6e-6 rad at
    8 sub-arcs and 7e-8 rad at 64."""
    t = _straight_then_bent(arm)
    phi = _closed_form_bend(arm, 0.25, d, "compressed")
    for sub_arcs, tolerance in ((None, 1e-5), (64, 2e-7)):
        _, rot = _augmented_section_ends(arm, t, 0.25, np.full(9, d), sub_arcs)
        assert _tangent_angle(np.eye(3), rot[1]) < 1e-12
        assert _tangent_angle(rot[1], rot[2]) == pytest.approx(phi, abs=tolerance)
