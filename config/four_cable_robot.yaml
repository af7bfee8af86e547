# Example: a fully constrained 4-cable planar frame (cables from the four corners),
# showing the optional per-cable keys.  The platform is a trapezoid, not similar to
# the base rectangle: a similar platform has a twin pose with the same four lengths.
frame_id: cdpm_base
sensors:
  length_stddev: 0.005        # [m]
  angle_stddev: 0.0175        # [rad], about 1 deg
workspace:
  x: [0.6, 2.4]
  y: [0.5, 1.5]
cables:
  - name: cable_1
    anchor: [0.0, 0.0]
    attachment: [-0.2, -0.1]
    length_joint: reel_1            # JointState name on cable_lengths (default: name)
    angle_joint: arm_1              # JointState name on cable_angles (default: name)
    angle_offset: 0.0               # theta_i = angle_sign * arm + angle_offset [rad]
    angle_sign: 1
  - name: cable_2
    anchor: [3.0, 0.0]
    attachment: [0.2, -0.1]
    length_joint: reel_2
    angle_joint: arm_2
    angle_offset: 3.141592653589793 # arm measured from the -X axis
    angle_sign: -1
  - name: cable_3
    anchor: [3.0, 2.0]
    attachment: [0.1, 0.1]
    length_joint: reel_3
    angle_joint: arm_3
    angle_stddev: 0.025             # per-cable override [rad]
  - name: cable_4
    anchor: [0.0, 2.0]
    attachment: [-0.1, 0.1]
    length_joint: reel_4
    angle_joint: arm_4
    length_stddev: 0.008            # per-cable override [m]
