"""Image player + segmenter, with the segmenter's parameters from config/segmenter.yaml.

Usage: ros2 launch flower_seg_ros segmenter.launch.py [images:=/path/to/folder] [rate:=0.5]
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    share = get_package_share_directory('flower_seg_ros')
    params = os.path.join(share, 'config', 'segmenter.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('images', default_value='',
                              description='Image folder (empty = bundled sample frames).'),
        DeclareLaunchArgument('rate', default_value='0.5', description='Frames per second.'),
        DeclareLaunchArgument('params_file', default_value=params,
                              description='Segmenter parameters file.'),
        Node(package='flower_seg_ros', executable='segmenter', name='segmenter',
             parameters=[LaunchConfiguration('params_file')], output='screen',
             emulate_tty=True),
        Node(package='flower_seg_ros', executable='image_player', name='image_player',
             parameters=[{'path': ParameterValue(LaunchConfiguration('images'), value_type=str),
                          'rate': ParameterValue(LaunchConfiguration('rate'), value_type=float),
                          'wait_for_subscribers': True}],
             output='screen', emulate_tty=True),
    ])
