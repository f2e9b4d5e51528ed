"""ROS-free core: the paper's Algorithm 1, one module per step.

image -> :mod:`portraits` (split) -> :mod:`network` (scores) -> :mod:`portraits` (fusion, Eq. 1)
-> :mod:`normalization` (softmax, Eq. 2) -> :mod:`refinement` (RGR; or DenseCRF, both, none)
-> :mod:`counting`.
:mod:`metrics` and :mod:`hsv_baseline` serve evaluation; :mod:`pipeline` wires the steps.
"""
