# The paper's simulation arm (Table I of "Mechanics for Tendon Actuated
# Multisection Continuum Arms"), base section first. SI units; B is the paper's
# bending stiffness in N m rad^-1 (read as EI in N m^2), K the axial stiffness in N/m.
arm:
  name: paper_table_I
  variant: paper            # paper | consistent (docs/design.md §3)
  sections:
    - name: base
      length: 0.60
      tendon_radius: 0.005
      axial_stiffness: 1.0e+6
      bending_stiffness: 2.2
      joint_offset: 0.0
    - name: mid
      length: 0.46
      tendon_radius: 0.003
      axial_stiffness: 2.0e+3
      bending_stiffness: 1.2
      joint_offset: 0.6981317007977318    # 2 pi / 9
    - name: tip
      length: 0.34
      tendon_radius: 0.002
      axial_stiffness: 6.0e+2
      bending_stiffness: 0.12
      joint_offset: 0.6981317007977318

# Limits the IK planner and the driver respect (tensions are positive newtons).
limits:
  tension_min: 0.0          # N
  tension_max: 300.0        # N, never commanded above this
  arc_length_min_fraction: 0.5   # every section keeps at least this fraction of its length
