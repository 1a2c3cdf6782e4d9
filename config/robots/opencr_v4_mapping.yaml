# How the opencr-mujoco FTDCR v4 recordings map onto the project's recording schema
# (tendon-arm convert --mapping this-file; docs/real_data.md).  The servo columns are
# in the authors' tendon order tendon0 ... tendon8 (the tendonK_idN labels of the pull
# file).  Checked against the data (docs/real_data.md, "Tendon order"): tendon0-2 end
# at the base section (a section-1 bend pulls every tendon, the distal ones only
# follow the path change); the authors count tendons the other way round from this
# project (tendon_i_2 is their second-next), so with their section offsets as they are
# the model is not a mirror image of the robot.
source: "ContinuumRoboticsLab/opencr-mujoco, MIT licence (LICENSE beside the data)"
time: {column: timestamp, unit: s}
group: {column: pattern_label, pattern: "^(.*?)(_hold)?$"}   # a hold joins its pattern
displacement:
  unit: mm
  sign: 1                   # the files' + is already "pulled in"
  columns:
    tendon_1_1: servo_4_mm  # tendon0
    tendon_1_2: servo_9_mm  # tendon2
    tendon_1_3: servo_3_mm  # tendon1
    tendon_2_1: servo_5_mm  # tendon3
    tendon_2_2: servo_8_mm  # tendon5
    tendon_2_3: servo_2_mm  # tendon4
    tendon_3_1: servo_6_mm  # tendon6
    tendon_3_2: servo_7_mm  # tendon8
    tendon_3_3: servo_1_mm  # tendon7
markers:
  - station: [3, 1.0]       # the tip marker (the arm file puts it 8 mm beyond the tip)
    columns: [tip_x, tip_y, tip_z]
    unit: mm
frame: mocap
