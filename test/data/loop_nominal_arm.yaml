arm:
  name: paper_table_I
  variant: consistent
  sections:
  - name: base
    length: 0.6
    tendon_radius: 0.005
    axial_stiffness: 1000000.0
    bending_stiffness: 2.2
    joint_offset: 0.0
  - name: mid
    length: 0.46
    tendon_radius: 0.003
    axial_stiffness: 2000.0
    bending_stiffness: 1.2
    joint_offset: 0.6981317007977318
  - name: tip
    length: 0.34
    tendon_radius: 0.002
    axial_stiffness: 600.0
    bending_stiffness: 0.12
    joint_offset: 0.6981317007977318
limits:
  tension_min: 0.0
  tension_max: 300.0
  arc_length_min_fraction: 0.5
