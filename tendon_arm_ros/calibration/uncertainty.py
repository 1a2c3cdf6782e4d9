"""What a least-squares fit knows about its parameters: the 95 % interval constants and
the parameter covariance from the Jacobian, shared by the calibrator and the doctor."""

from __future__ import annotations

import numpy as np
from scipy.stats import norm

#: the confidence level of every interval the calibrator and the doctor report
LEVEL = 0.95
#: two-sided 95 % quantile of the standard normal distribution (1.95996...)
Z95 = float(norm.ppf(0.5 + LEVEL / 2))
#: the percentiles that bound a 95 % interval of a bootstrap sample (2.5, 97.5)
PERCENTILES95 = (50.0 * (1.0 - LEVEL), 50.0 * (1.0 + LEVEL))

#: relative ridge added to an information matrix before it is inverted (a conditioning
#: guard only: far below any variance a fit reports)
RIDGE = 1e-14


def covariance_from_information(information: np.ndarray, ridge: float = RIDGE) -> np.ndarray:
    """The inverse of an information matrix (``J^T J``, scaled, plus any prior).

    A plain inverse, not ``pinv``: a direction the data cannot see must come out with a
    huge variance, whereas ``pinv`` drops it and reports it as known exactly.  A ridge of
    ``ridge * trace`` keeps an exactly singular matrix invertible; a matrix that is still
    not invertible raises :class:`numpy.linalg.LinAlgError`.
    """
    a = np.asarray(information, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"information must be a square matrix, got shape {a.shape}")
    jitter = ridge * max(float(np.trace(a)), 1e-300)
    return np.linalg.inv(a + jitter * np.eye(a.shape[0]))


def parameter_covariance(jacobian: np.ndarray, residual_variance: float = 1.0,
                         ridge: float = RIDGE) -> np.ndarray:
    """``s^2 (J^T J)^-1``: the linearised covariance of least-squares parameters, with
    ``jacobian`` (n, p) of the residuals and ``residual_variance`` ``s^2``."""
    j = np.asarray(jacobian, dtype=float)
    return residual_variance * covariance_from_information(j.T @ j, ridge)
