"""A real robot's recordings through the whole pipeline (pure; no ROS).

* :mod:`.chain`: a third-party recording -> calibration of the arm file -> the mismatch
  doctor -> a report on a held-out recording (``tendon-arm real``).
"""
