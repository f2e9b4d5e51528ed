"""Image player + segmenter, with the segmenter's parameters from config/segmenter.yaml.

Usage: ros2 launch flower_seg_ros segmenter.launch.py [images:=/path/to/folder] [rate:=0.5]
       [params_file:=/path/to/segmenter.yaml]

A ``params_file`` that is not a readable file stops the launch at once (launch_ros alone only
warns and starts the node with its defaults). When the segmenter ends, the launch ends with
it (the player would otherwise wait for a subscriber forever); when it ends with an error
(bad start-up input, its one error line above), ``ros2 launch`` exits with status 1.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, RegisterEventHandler, Shutdown
from launch.event_handlers import OnProcessExit
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def _segmenter(context):
    params_file = LaunchConfiguration('params_file').perform(context)
    if not (os.path.isfile(params_file) and os.access(params_file, os.R_OK)):
        raise RuntimeError(f'params_file {params_file}: not a readable file')
    segmenter = Node(package='flower_seg_ros', executable='segmenter', name='segmenter',
                     parameters=[params_file], output='screen', emulate_tty=True)
    return [segmenter,
            RegisterEventHandler(OnProcessExit(target_action=segmenter,
                                               on_exit=_on_segmenter_exit))]


def _on_segmenter_exit(event, context):
    if context.is_shutdown:
        return None   # stopping already (Ctrl-C); a second Shutdown would hang the launch
    if event.returncode != 0:
        # An exception is the one way a launch file makes `ros2 launch` exit non-zero.
        raise RuntimeError(f'segmenter exited with status {event.returncode}')
    return [Shutdown(reason='segmenter exited')]


def generate_launch_description():
    share = get_package_share_directory('flower_seg_ros')
    params = os.path.join(share, 'config', 'segmenter.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('images', default_value='',
                              description='Image folder (empty = bundled sample frames).'),
        DeclareLaunchArgument('rate', default_value='0.5', description='Frames per second.'),
        DeclareLaunchArgument('params_file', default_value=params,
                              description='Segmenter parameters file.'),
        OpaqueFunction(function=_segmenter),
        Node(package='flower_seg_ros', executable='image_player', name='image_player',
             parameters=[{'path': ParameterValue(LaunchConfiguration('images'), value_type=str),
                          'rate': ParameterValue(LaunchConfiguration('rate'), value_type=float),
                          'wait_for_subscribers': True}],
             output='screen', emulate_tty=True),
    ])
