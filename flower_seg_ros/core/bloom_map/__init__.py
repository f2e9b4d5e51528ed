"""The bloom map: per-tree flower counts from a drive along a row (ROS-free).

One flower becomes one landmark however many frames see it. The steps, one module each:
:mod:`.geometry` (rigid transforms, rays onto the canopy), :mod:`.depth` (a depth image
sampled per detection: flowers at their depth instead), :mod:`.association` (detections of a
frame matched to the landmarks in 3D), :mod:`.trees` (the trees file, landmarks to trees),
:mod:`.mapper` (the frames in, the counts, the density grid and the saved state out).
"""
