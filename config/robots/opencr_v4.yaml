# The opencr-mujoco "FTDCR v4" continuum robot (Continuum Robotics Lab, University of
# Toronto; recordings under ../shared/data/real/opencr_mujoco_v4, MIT licence), from its
# published geometry only -- nothing here is fitted (docs/real_data.md).
#
# One superelastic rod (radius 0.5 mm, E = 50 GPa) through three sections:
#   B = E pi r^4 / 4 = 2.4544e-3 N m^2 (every section),
#   K = E pi r^2 / (3 L) per section, eq. (6) with 3K (three springs in parallel).
# Tendons 4.5 mm from the backbone, 120 deg apart; the published section offsets
# -3.03 / -2.52 / -2.01 rad turn each section's tendon pattern (plane_offset).
# The servos set tendon displacement: each tendon is a series spring with a pretension.
# Series stiffness and pretension are not published as geometry: round nominal values
# here (3000 N/m, 2 N), fitted by `tendon-arm calibrate`.
arm:
  name: opencr_ftdcr_v4
  variant: consistent       # one continuous rod: moments sum as curvatures
  sections:
    - name: proximal
      length: 0.060
      tendon_radius: 0.0045
      axial_stiffness: 218166.0
      bending_stiffness: 2.4544e-3
      plane_offset: -3.03
    - name: middle
      length: 0.0625
      tendon_radius: 0.0045
      axial_stiffness: 209440.0
      bending_stiffness: 2.4544e-3
      plane_offset: -2.52
    - name: distal
      length: 0.064
      tendon_radius: 0.0045
      axial_stiffness: 204531.0
      bending_stiffness: 2.4544e-3
      plane_offset: -2.01

actuation:
  mode: displacement
  series_stiffness: 3000.0  # N/m per tendon
  pretension: 2.0           # N per tendon at zero displacement in the unloaded straight arm
  slack_smoothing: 0.0      # exact max(0, .)

measurement:
  frame: mocap
  tip_marker_offset: 0.008  # m: the marker sits about 8 mm beyond the last section's tip
  registration:             # p_mocap = R p_base + translation; fitted by calibration
    translation: [0.0, 0.0, 0.0]
    rotation: [3.141592653589793, 0.0, 0.0]   # the arm stands up (+z) in the mocap frame

limits:
  tension_min: 0.0
  tension_max: 60.0
  arc_length_min_fraction: 0.5
