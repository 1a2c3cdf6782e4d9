# The Table I arm (config/arm.yaml) with a physics: block for the Cosserat-rod
# simulator (tendon_arm_ros.physics; schema in docs/physics.md).  Every effect is
# optional and off when its key is missing.  SI units; per-section lists are
# base first, per-tendon lists in tendon_1_1 ... tendon_3_3 order.
arm:
  name: paper_table_I_with_physics
  variant: consistent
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
      joint_offset: 0.6981317007977318
    - name: tip
      length: 0.34
      tendon_radius: 0.002
      axial_stiffness: 6.0e+2
      bending_stiffness: 0.12
      joint_offset: 0.6981317007977318
limits:
  tension_min: 0.0
  tension_max: 300.0
  arc_length_min_fraction: 0.5
physics:
  gravity:
    vector: [0.0, 0.0, -9.81]            # m/s^2 in tendon_arm_base (the arm hangs)
    linear_density: [0.06, 0.04, 0.02]   # kg per m of undeformed backbone
    spacer_mass: [0.002, 0.0015, 0.001]  # kg per spacer disc
    spacers_per_section: [10, 8, 6]      # at fractions k/n, k = 1..n
  # the same effect names and keys as the doctor's effects: block (docs/doctor.md)
  tip_load:
    force: [0.0, 0.0, 0.0]               # N, base frame (a payload of m kg: [0, 0, -9.81 m])
    moment: [0.0, 0.0, 0.0]              # N m, base frame
  plane_offset:
    offset: [0.0, 0.0, 0.0]              # rad, tendon pattern rotation per section (like beta)
  routing_radius:
    scale: [1.0, 1.0, 1.0]               # tendon radius of each section scaled
  # torsion:                             # present = finite GJ (else torsion is rigid)
  #   helix_rate: [0.0, 0.0, 0.0]        # rad/m, right-handed about the tangent
  #   torsional_stiffness: [...]         # N m^2 per section; omitted -> EI / 1.3
  nonconstant_curvature:
    ei_gradient: [0.0, 0.0, 0.0]         # EI(u) = B (1 + g (1/2 - u)) along each section
  stiffness:
    scale: [1.0, 1.0, 1.0]               # B of each section scaled
  friction:
    coefficient: 0.05                    # capstan mu (tendon-spacer)
  load_cell_bias:
    bias: [0.2, -0.1, 0.0, 0.1, 0.0, -0.2, 0.0, 0.1, 0.0]  # N: reported = gain * true + bias
  load_cell_gain:
    gain: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
  constitutive:
    moment_law: compressed               # compressed | textbook
    axial_reading: 3K                    # 3K (EA = 3 K L) | K (EA = K L)
    shear_stiffness: 1.0e+6              # GA, N
  solver:
    steps_per_section: 20                # >= 20 (also the output stations per section)
    tolerance: 1.0e-6                    # m, estimated position error of the result
    max_iterations: 25
