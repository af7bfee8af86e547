# Spatial, fully constrained 8-cable robot: cables from the 8 corners of a
# 4 m x 3 m x 3 m frame to the corners of a 0.4 m cube platform, crossed
# vertically (the floor anchors pull the platform's upper corners, the top
# anchors its lower ones), which keeps the lengths-only information well
# conditioned over the workspace.  Each anchor carries a two-axis gimbal whose
# mount x axis points at the centre of the workspace (docs/spatial.md).
# Units: metres and radians; base frame REP-103 (z up), origin on the floor in
# the middle of the frame.
frame_id: cdpm_base
sensors:
  length_stddev: 0.005         # [m], reel encoder + cable model error
  angle_stddev: 0.0175        # [rad] (1 deg), each gimbal angle
# Region the simulator moves in and the evaluation grids over [m].
workspace:
  x: [-0.8, 0.8]
  y: [-0.6, 0.6]
  z: [1, 2]
cables:
  - name: cable_1
    anchor: [-2, -1.5, 0]        # b_i [m], base frame
    attachment: [-0.2, -0.2, 0.2]   # p_i [m], platform frame
    mount_rpy: [0, -0.5404, 0.6435]   # gimbal mount: x axis at the workspace centre
  - name: cable_2
    anchor: [-2, 1.5, 0]
    attachment: [-0.2, 0.2, 0.2]
    mount_rpy: [0, -0.5404, -0.6435]
  - name: cable_3
    anchor: [2, -1.5, 0]
    attachment: [0.2, -0.2, 0.2]
    mount_rpy: [0, -0.5404, 2.498]
  - name: cable_4
    anchor: [2, 1.5, 0]
    attachment: [0.2, 0.2, 0.2]
    mount_rpy: [0, -0.5404, -2.498]
  - name: cable_5
    anchor: [-2, -1.5, 3]
    attachment: [-0.2, -0.2, -0.2]
    mount_rpy: [0, 0.5404, 0.6435]
  - name: cable_6
    anchor: [-2, 1.5, 3]
    attachment: [-0.2, 0.2, -0.2]
    mount_rpy: [0, 0.5404, -0.6435]
  - name: cable_7
    anchor: [2, -1.5, 3]
    attachment: [0.2, -0.2, -0.2]
    mount_rpy: [0, 0.5404, 2.498]
  - name: cable_8
    anchor: [2, 1.5, 3]
    attachment: [0.2, 0.2, -0.2]
    mount_rpy: [0, 0.5404, -2.498]
