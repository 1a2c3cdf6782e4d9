"""The paper's Section IV trajectories and Jacobian (model/task_paths.py,
model/kinematics.py) against ``paper_reference.yaml``."""

from __future__ import annotations

import re

import numpy as np
import pytest

from tendon_arm_ros.model import default_arm
from tendon_arm_ros.model.kinematics import central_difference_jacobian, jacobian
from tendon_arm_ros.model.task_paths import paper_helix, paper_line

# "[0.7 cos(4 pi t), 0.7 sin(4 pi t), -1.2 + 0.4 t], t in [0, 1]"
_NUMBER = r"(-?\d+(?:\.\d+)?)"
HELIX_FORMULA = re.compile(
    rf"\[{_NUMBER} cos\({_NUMBER} pi t\), {_NUMBER} sin\({_NUMBER} pi t\), "
    rf"{_NUMBER} \+ {_NUMBER} t\], t in \[{_NUMBER}, {_NUMBER}\]")


@pytest.fixture(scope="module")
def section_iv(paper_reference) -> dict:
    return paper_reference["section_IV_trajectories"]


def reference_helix(formula: str, points: int) -> np.ndarray:
    match = HELIX_FORMULA.fullmatch(formula.strip())
    assert match, f"helix formula not understood: {formula!r}"
    ax, wx, ay, wy, z0, dz, t0, t1 = (float(v) for v in match.groups())
    t = np.linspace(t0, t1, points)
    return np.stack([ax * np.cos(wx * np.pi * t), ay * np.sin(wy * np.pi * t), z0 + dz * t],
                    axis=1)


def test_line_is_the_papers(section_iv):
    points = section_iv["points"]
    start, end = (np.array(section_iv["line"][k], dtype=float) for k in ("start_m", "end_m"))
    line = paper_line()
    assert line.shape == (points, 3)
    np.testing.assert_allclose(line[0], start, atol=1e-15)
    np.testing.assert_allclose(line[-1], end, atol=1e-15)
    expected = start + np.linspace(0.0, 1.0, points)[:, None] * (end - start)
    np.testing.assert_allclose(line, expected, atol=1e-15)


def test_helix_is_the_papers(section_iv):
    points = section_iv["points"]
    helix = paper_helix()
    assert helix.shape == (points, 3)
    np.testing.assert_allclose(helix, reference_helix(section_iv["helix"], points), atol=1e-15)
    for n in (2, 17):
        np.testing.assert_allclose(paper_helix(n), reference_helix(section_iv["helix"], n),
                                   atol=1e-15)


def test_helix_formula_parser_reads_other_numbers():
    """The reference parser reads the numbers, it does not recognise one string."""
    h = reference_helix("[0.5 cos(2 pi t), 0.25 sin(2 pi t), -1.0 + 0.1 t], t in [0, 0.5]", 3)
    np.testing.assert_allclose(h, [[0.5, 0.0, -1.0], [0.5 * np.cos(np.pi / 2), 0.25, -0.975],
                                   [-0.5, 0.0, -0.95]], atol=1e-15)


def test_jacobian_is_the_papers_central_difference(section_iv):
    """Section IV: central differences with step 1e-3 N; the default step is the paper's
    and agrees with the exact (complex-step) Jacobian to its truncation error."""
    match = re.search(r"central differences, step ([0-9.e-]+)", section_iv["jacobian"])
    assert match, section_iv["jacobian"]
    step = float(match.group(1))
    arm = default_arm()
    t = np.array([12.0, 3.0, 1.5, 4.0, 9.0, 1.0, 2.5, 2.0, 6.0])
    paper = central_difference_jacobian(arm, t)
    np.testing.assert_array_equal(paper, central_difference_jacobian(arm, t, step=step))
    exact = jacobian(arm, t)
    assert np.abs(paper - exact).max() < 1e-8 * np.abs(exact).max()
    assert np.abs(central_difference_jacobian(arm, t, step=1.0) - exact).max() > \
        1e3 * np.abs(paper - exact).max()  # the step matters at this tolerance
