# A featureless 12 m x 2 m corridor (the reflective-marker paper's setting),
# ROS map_server format; `markers` (our addition) lists the retro-reflective
# markers on the walls, map frame, metres: indistinguishable from one another.
# All on one wall (y = 0): a pair on opposite walls looks the same after a
# half turn about its midpoint, so it cannot tell the robot's heading; and
# unevenly spaced (3.5 m, 1.5 m), so no shift along the corridor maps two of
# them onto two others.
image: corridor.pgm
resolution: 0.05
origin: [-0.5, -0.5, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
markers: [[2.5, 0.0], [6.0, 0.0], [7.5, 0.0]]
