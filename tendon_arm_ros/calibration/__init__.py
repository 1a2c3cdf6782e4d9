"""Calibrating an arm file's parameters from a recording (pure numpy/scipy).

* :mod:`.arm_fit`: :class:`~.arm_fit.Calibrator`, a least-squares fit of chosen arm-file
  parameters (B, radii, plane offsets, registration, ...) with grouped cross-validation
  and intervals;
* :mod:`.uncertainty`: the Wald intervals and covariances it shares with the doctor.

The load cells' gains are calibrated elsewhere (``hardware/sensor_calibration.py``).
"""
