# Spatial, suspended (crane-like) 8-cable robot: all anchors 3 m up, two at
# each corner of a 4 m x 3 m frame, to a 0.4 m cube platform that gravity
# keeps the cables taut.  The two cables of a corner go to the nearest
# vertical edge of the platform, one to its upper and one to its lower end, so
# the platform's tilt is observable from the lengths.  (The crossed variant,
# upper and lower cables to opposite edges, has a second likelihood minimum
# 10-15 deg away in about 1 % of the poses: RMS 2 % above the bound; this one
# stays on it, docs/spatial.md.)  Two-axis gimbals at the anchors, mount x
# axis at the centre of the workspace.
# Units: metres and radians; base frame REP-103 (z up), origin on the floor.
frame_id: cdpm_base
sensors:
  length_stddev: 0.005         # [m], reel encoder + cable model error
  angle_stddev: 0.0175        # [rad] (1 deg), each gimbal angle
# Region the simulator moves in and the evaluation grids over [m].
workspace:
  x: [-0.8, 0.8]
  y: [-0.6, 0.6]
  z: [0.8, 2]
cables:
  - name: cable_1
    anchor: [-2, -1.35, 3]        # b_i [m], base frame
    attachment: [-0.2, -0.2, 0.2]   # p_i [m], platform frame
    mount_rpy: [0, 0.5855, 0.5937]   # gimbal mount: x axis at the workspace centre
  - name: cable_2
    anchor: [-1.85, -1.5, 3]
    attachment: [-0.2, -0.2, -0.2]
    mount_rpy: [0, 0.5915, 0.6813]
  - name: cable_3
    anchor: [-2, 1.35, 3]
    attachment: [-0.2, 0.2, 0.2]
    mount_rpy: [0, 0.5855, -0.5937]
  - name: cable_4
    anchor: [-1.85, 1.5, 3]
    attachment: [-0.2, 0.2, -0.2]
    mount_rpy: [0, 0.5915, -0.6813]
  - name: cable_5
    anchor: [2, -1.35, 3]
    attachment: [0.2, -0.2, 0.2]
    mount_rpy: [0, 0.5855, 2.548]
  - name: cable_6
    anchor: [1.85, -1.5, 3]
    attachment: [0.2, -0.2, -0.2]
    mount_rpy: [0, 0.5915, 2.46]
  - name: cable_7
    anchor: [2, 1.35, 3]
    attachment: [0.2, 0.2, 0.2]
    mount_rpy: [0, 0.5855, -2.548]
  - name: cable_8
    anchor: [1.85, 1.5, 3]
    attachment: [0.2, 0.2, -0.2]
    mount_rpy: [0, 0.5915, -2.46]
