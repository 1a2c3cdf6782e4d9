"""The shared uncertainty helpers of the calibrator and the doctor."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from tendon_arm_ros.calibration import arm_fit as calibrate
from tendon_arm_ros.calibration.uncertainty import (
    PERCENTILES95,
    Z95,
    covariance_from_information,
    parameter_covariance,
)
from tendon_arm_ros.diagnosis.doctor import effect_rules, intervals, nuisance


def test_z95_is_the_two_sided_95_percent_normal_quantile():
    assert norm.cdf(Z95) - norm.cdf(-Z95) == pytest.approx(0.95, abs=1e-12)
    assert abs(Z95 - 1.959963984540054) < 1e-12
    # one constant, not copies
    assert calibrate.Z95 is Z95 and intervals.Z95 is Z95 and nuisance.Z95 is Z95 \
        and effect_rules.Z95 is Z95
    np.testing.assert_allclose(PERCENTILES95, (2.5, 97.5), atol=1e-12, rtol=0)


def test_parameter_covariance_is_the_spread_of_least_squares_estimates():
    """Monte Carlo: refit a linear model y = J x + noise many times; the covariance of
    the estimates is s^2 (J^T J)^-1."""
    rng = np.random.default_rng(3)
    J = rng.normal(size=(40, 3)) @ np.diag([1.0, 0.3, 5.0])
    J[:, 1] += 0.8 * J[:, 0]  # correlated parameters: off-diagonal terms matter
    sigma = 0.05
    noise = rng.normal(0.0, sigma, size=(4000, 40))
    estimates = np.linalg.lstsq(J, noise.T, rcond=None)[0].T
    empirical = np.cov(estimates, rowvar=False)
    predicted = parameter_covariance(J, sigma ** 2)
    np.testing.assert_allclose(predicted, empirical, rtol=0.1,
                               atol=0.1 * np.sqrt(np.outer(np.diag(empirical),
                                                           np.diag(empirical))).max())
    np.testing.assert_allclose(predicted, sigma ** 2 * np.linalg.inv(J.T @ J), rtol=1e-9)


def test_a_direction_the_data_cannot_see_gets_a_huge_variance_not_none():
    rng = np.random.default_rng(4)
    J = np.column_stack([rng.normal(size=30), np.zeros(30)])  # parameter 2 never seen
    cov = parameter_covariance(J, 1.0)
    assert cov[1, 1] > 1e10 * cov[0, 0]
    # what pinv would have said: known exactly
    assert np.linalg.pinv(J.T @ J)[1, 1] == 0.0


def test_the_information_matrix_must_be_square():
    with pytest.raises(ValueError, match="square"):
        covariance_from_information(np.ones((3, 2)))
