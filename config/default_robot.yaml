# Default robot: a paper-like planar 3-cable CDPM (Garant et al. 2017, Sect. 6 uses
# a 3-cable robot whose numbers are not published): anchors at two top corners and
# the bottom-right corner of a 2 m frame, a 0.4 m x 0.2 m platform.  Chosen so that
# at phi = 0 the three cable lines are concurrent nowhere in the workspace (where
# they are, as at some larger rotations, lengths only and angles only are both
# singular; the fusion is not).
# Units: metres and radians; base frame REP-103 (x right, y up, z out of the plane).
frame_id: cdpm_base
sensors:
  length_stddev: 0.015        # [m], reel encoder + cable model error (paper: 1.5 cm)
  angle_stddev: 0.02          # [rad], cable-angle sensor (paper: 1.15 deg)
# Optional: region the simulator moves in and the evaluation grids over [m].
workspace:
  x: [0.45, 1.55]
  y: [0.35, 1.35]
cables:
  - name: cable_1
    anchor: [0.0, 2.0]        # b_i [m], base frame
    attachment: [-0.2, 0.1]   # p'_i [m], platform frame
  - name: cable_2
    anchor: [2.0, 2.0]
    attachment: [0.2, 0.1]
  - name: cable_3
    anchor: [2.0, 0.0]
    attachment: [0.2, -0.1]
