# Parameters of the forward-kinematics publisher (fk_node), any namespace.
# ros2 run tendon_arm_ros fk_node --ros-args -r __ns:=/tendon_arm --params-file fk.yaml
/**/fk_node:
  ros__parameters:
    arm_file: ""              # arm YAML; empty = the package's config/arm.yaml (Table I)
    model_file: ""            # augmented model exported by the mismatch doctor (effects: block)
    variant: ""               # paper | consistent | empty = the file's
    stations_per_section: 20  # backbone Path stations per section (1..500)
    spacers_per_section: 5    # spacer spheres per section in backbone_markers (1..100)
    publish_markers: true     # visualization_msgs/MarkerArray for RViz
    visualization_rate: 30.0  # Hz cap on backbone + backbone_markers (0 = every input)
    negative_tension_tolerance: 0.5  # N below 0 read as a slack tendon
    publish_tf: true          # section-end frames on /tf, the tip frame on /tf_static
    publish_mount: true       # the mount on /tf_static (false: a URDF places the base)
    mount_parent_frame: world           # tendon_arm_base hangs in this frame ...
    mount_translation: [0.0, 0.0, 0.0]  # ... at this origin (m) ...
    mount_rotation: [0.0, 0.0, 0.0, 1.0]  # ... turned by this quaternion (x, y, z, w)
