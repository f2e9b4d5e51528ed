"""Fruit-tree flower segmentation and bloom-intensity counting for ROS 2.

The pipeline lives in :mod:`flower_seg_ros.core` and never imports rclpy; the ROS node
(:mod:`flower_seg_ros.segmenter_node`) is a thin adapter over it.
"""

__version__ = '0.1.0'
