# A featureless 12 m x 2 m corridor (the reflective-marker paper's setting),
# ROS map_server format; `markers` (our addition) lists the retro-reflective
# markers on the walls, map frame, metres: indistinguishable from one another,
# placed unevenly so that a sequence of them tells where along the corridor.
image: corridor.pgm
resolution: 0.05
origin: [-0.5, -0.5, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
markers: [[2.5, 2.0], [6.0, 0.0], [7.5, 2.0], [10.5, 0.0]]
