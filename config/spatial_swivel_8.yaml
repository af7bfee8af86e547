# Spatial, fully constrained 8-cable robot with swivel pulleys: cables from the 8
# corners of a 4 m x 4 m x 3 m frame to the corners of a 0.5 m cube platform,
# crossed vertically (the floor anchors pull the platform's upper corners, the
# top anchors its lower ones).  Every cable leaves the frame over a swivel
# pulley (docs/spatial.md, sect. 11): the reel sits below the floor (above the
# ceiling), the cable runs up (down) the vertical swivel axis into the pulley,
# wraps it and leaves tangentially towards the platform.  The two encoders of a
# pulley are the cable's angle joints: the swivel angle about the axis, zero
# towards the centre of the workspace, and the wrap angle, the angle between
# the axis and the free cable (30-80 deg over the workspace, swivel within
# +-30 deg).  The anchor is the point of the axis where the cable first
# touches the pulley.
# Units: metres and radians; base frame REP-103 (z up), origin on the floor in
# the middle of the frame.
frame_id: cdpm_base
sensors:
  length_stddev: 0.005         # [m], reel encoder + cable model error
  angle_stddev: 0.0175        # [rad] (1 deg), each pulley encoder
# Region the simulator moves in and the evaluation grids over [m].
workspace:
  x: [-0.8, 0.8]
  y: [-0.8, 0.8]
  z: [1, 2]
cables:
  - name: cable_1
    anchor: [-2, -2, 0]            # b_i [m], base frame: on the swivel axis
    attachment: [-0.25, -0.25, 0.25]   # p_i [m], platform frame
    swivel: {axis: [0, 0, 1], reference: [1, 1, 0], radius: 0.04}   # reference: swivel angle 0
  - name: cable_2
    anchor: [-2, 2, 0]
    attachment: [-0.25, 0.25, 0.25]
    swivel: {axis: [0, 0, 1], reference: [1, -1, 0], radius: 0.04}
  - name: cable_3
    anchor: [2, -2, 0]
    attachment: [0.25, -0.25, 0.25]
    swivel: {axis: [0, 0, 1], reference: [-1, 1, 0], radius: 0.04}
  - name: cable_4
    anchor: [2, 2, 0]
    attachment: [0.25, 0.25, 0.25]
    swivel: {axis: [0, 0, 1], reference: [-1, -1, 0], radius: 0.04}
  - name: cable_5
    anchor: [-2, -2, 3]
    attachment: [-0.25, -0.25, -0.25]
    swivel: {axis: [0, 0, -1], reference: [1, 1, 0], radius: 0.05}
  - name: cable_6
    anchor: [-2, 2, 3]
    attachment: [-0.25, 0.25, -0.25]
    swivel: {axis: [0, 0, -1], reference: [1, -1, 0], radius: 0.05}
  - name: cable_7
    anchor: [2, -2, 3]
    attachment: [0.25, -0.25, -0.25]
    swivel: {axis: [0, 0, -1], reference: [-1, 1, 0], radius: 0.05}
  - name: cable_8
    anchor: [2, 2, 3]
    attachment: [0.25, 0.25, -0.25]
    swivel: {axis: [0, 0, -1], reference: [-1, -1, 0], radius: 0.05}
