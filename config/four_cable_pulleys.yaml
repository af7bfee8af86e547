# Example: the 4-cable frame of four_cable_robot.yaml with every cable leaving the frame
# over a 3 cm pulley in the plane (docs/pulleys.md).  The anchor is the pulley centre; the
# reels stand below (cables 1, 2) and above (cables 3, 4) the pulleys, each cable running
# up (down) the outer side of its pulley and wrapping about 55 deg over it.
frame_id: cdpm_base
sensors:
  length_stddev: 0.005        # [m]
  angle_stddev: 0.0175        # [rad], about 1 deg
workspace:
  x: [0.6, 2.4]
  y: [0.5, 1.5]
cables:
  - name: cable_1
    anchor: [0.0, 0.0]              # pulley centre [m], base frame
    attachment: [-0.2, -0.1]
    pulley:
      radius: 0.03                  # [m]
      side: -1                      # clockwise around the centre, reel -> platform
      entry_angle: -1.5707963267948966   # the reel lies below the pulley
    length_offset: 0.0              # reported = length_scale * l + length_offset [m]
    length_scale: 1.0
    uncertainty:                    # 1-sigma of how well each parameter is known
      anchor: 0.001                 # [m] per coordinate
      attachment: 0.001             # [m] per coordinate
      pulley_radius: 0.0005         # [m]
      length_offset: 0.001          # [m]
      length_scale: 0.0001
      angle_offset: 0.002           # [rad]
  - name: cable_2
    anchor: [3.0, 0.0]
    attachment: [0.2, -0.1]
    pulley: {radius: 0.03, side: 1, entry_angle: -1.5707963267948966}
  - name: cable_3
    anchor: [3.0, 2.0]
    attachment: [0.1, 0.1]
    pulley: {radius: 0.03, side: -1, entry_angle: 1.5707963267948966}
  - name: cable_4
    anchor: [0.0, 2.0]
    attachment: [-0.1, 0.1]
    pulley: {radius: 0.03, side: 1, entry_angle: 1.5707963267948966}
