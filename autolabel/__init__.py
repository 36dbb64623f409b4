"""autolabel: the pure library (geometry, data formats, simulator, M²-Track, SEMIM).

It imports numpy, torch and open3d, and nothing else of this project.
Frames: the LiDAR frame, x forward, y left, z up; metres; radians.
Boxes: 7 numbers (x, y, z, w, l, h, yaw), centre of the box, l along the heading, yaw about z.
"""

__version__ = "0.1.0"
