"""Segmenter + bloom mapper of one camera: its images in, flowers per tree out.

Usage: ros2 launch flower_seg_ros bloom_map.launch.py [namespace:=cam0] [image:=image]
       [camera_info:=camera_info] [depth:=depth] [use_sim_time:=false] [trees_file:=trees.csv]
       [output_file:=counts.csv] [state_file:=map_state.json] [row_offset:=1.5]
       [params_file:=/path/to/segmenter.yaml] [split_touching:=true] [split_depth:=0.25]
       [auto_scale:=true] [crf_bilateral_srgb:=13.0]

Both nodes run in ``namespace`` (default: none). The segmenter subscribes ``image`` and the
mapper ``camera_info`` (relative names resolve in the namespace, so ``image:=color/image_raw``
is ``/cam0/color/image_raw``; an absolute name is taken as it is); the segmenter's
``detections`` feed the mapper's within the namespace. ``use_sim_time:=true`` for a bag
played with ``ros2 bag play --clock``. The mapper's parameters default to the node's
(``bloom_mapper_node.PARAMETERS``); the segmenter's come from ``params_file`` (default the
installed ``config/segmenter.yaml``), which must be a readable file, as in
``segmenter.launch.py``, except how it counts: a map needs each flower of a cluster, so
``split_touching`` and ``split_depth`` are launch arguments with the map's defaults
(``core.defaults.BLOOM_MAP_SPLIT_TOUCHING``, ``BLOOM_MAP_SPLIT_DEPTH``) and win over the file;
and a row camera's blossoms are as large as its range and lens make them, so ``auto_scale``
(true: the segmenter chooses ``scale`` from the first frames with flowers, as ``flower-seg
map`` does) wins over it too, as does ``crf_bilateral_srgb`` (a map's CRF colour width,
``core.defaults.BLOOM_MAP_CRF_BILATERAL_SRGB``).
When a node ends the launch ends with it; with an error (a bad start-up input, its one error
line above) ``ros2 launch`` exits with status 1.
"""

import os

from ament_index_python.packages import get_package_share_directory
from flower_seg_ros.bloom_mapper_node import PARAMETERS
from flower_seg_ros.core.defaults import (
    BLOOM_MAP_CRF_BILATERAL_SRGB, BLOOM_MAP_SPLIT_DEPTH, BLOOM_MAP_SPLIT_TOUCHING)
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, RegisterEventHandler, Shutdown
from launch.event_handlers import OnProcessExit
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

#: The mapper parameters given as launch arguments, with their types.
MAPPER_ARGUMENTS = {'trees_file': str, 'output_file': str, 'state_file': str, 'row_offset': float}
#: The segmenter as a map needs it: launch argument -> (type, default, description).
MAP_SEGMENTER_ARGUMENTS = {
    'split_touching': (bool, BLOOM_MAP_SPLIT_TOUCHING,
                       'segmenter: split touching flowers when counting (each flower of a '
                       'cluster on the map).'),
    'split_depth': (float, BLOOM_MAP_SPLIT_DEPTH,
                    'segmenter: px a distance peak must rise above its saddle to split.'),
    'auto_scale': (bool, True, 'segmenter: choose scale from the first frames with flowers '
                               '(false: the scale of params_file).'),
    'crf_bilateral_srgb': (float, BLOOM_MAP_CRF_BILATERAL_SRGB,
                           "segmenter: the CRF's colour width for counting clusters."),
}


def _nodes(context):
    params_file = LaunchConfiguration('params_file').perform(context)
    if not (os.path.isfile(params_file) and os.access(params_file, os.R_OK)):
        raise RuntimeError(f'params_file {params_file}: not a readable file')
    namespace = LaunchConfiguration('namespace')
    sim_time = {'use_sim_time': ParameterValue(LaunchConfiguration('use_sim_time'),
                                               value_type=bool)}
    segmenter = Node(package='flower_seg_ros', executable='segmenter', name='segmenter',
                     namespace=namespace,
                     parameters=[params_file, sim_time, {
                         name: ParameterValue(LaunchConfiguration(name), value_type=kind)
                         for name, (kind, _, _) in MAP_SEGMENTER_ARGUMENTS.items()}],
                     remappings=[('image', LaunchConfiguration('image'))],
                     output='screen', emulate_tty=True)
    mapper = Node(package='flower_seg_ros', executable='bloom_mapper', name='bloom_mapper',
                  namespace=namespace,
                  parameters=[sim_time, {name: ParameterValue(LaunchConfiguration(name),
                                                              value_type=kind)
                                         for name, kind in MAPPER_ARGUMENTS.items()}],
                  remappings=[('camera_info', LaunchConfiguration('camera_info')),
                              ('depth', LaunchConfiguration('depth'))],
                  output='screen', emulate_tty=True)
    return [segmenter, mapper] + [
        RegisterEventHandler(OnProcessExit(target_action=node, on_exit=_on_exit))
        for node in (segmenter, mapper)]


def _on_exit(event, context):
    if context.is_shutdown:
        return None   # stopping already (Ctrl-C); a second Shutdown would hang the launch
    if event.returncode != 0:
        # An exception is the one way a launch file makes `ros2 launch` exit non-zero.
        raise RuntimeError(f'{event.action.node_name} exited with status {event.returncode}')
    return [Shutdown(reason=f'{event.action.node_name} exited')]


def generate_launch_description():
    share = get_package_share_directory('flower_seg_ros')
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description="Namespace of both nodes (the camera's)."),
        DeclareLaunchArgument('image', default_value='image',
                              description="The segmenter's input image topic."),
        DeclareLaunchArgument('camera_info', default_value='camera_info',
                              description='The camera info topic of that image.'),
        DeclareLaunchArgument('depth', default_value='depth',
                              description='Depth images aligned with the image (optional).'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='Use /clock (a bag played with --clock).'),
        DeclareLaunchArgument('params_file',
                              default_value=os.path.join(share, 'config', 'segmenter.yaml'),
                              description='Segmenter parameters file.'),
    ] + [DeclareLaunchArgument(name, default_value=str(PARAMETERS[name][0]),
                               description=f'bloom_mapper: {PARAMETERS[name][1]}.')
         for name in MAPPER_ARGUMENTS] + [
        DeclareLaunchArgument(name, default_value=str(default).lower(), description=text)
        for name, (_, default, text) in MAP_SEGMENTER_ARGUMENTS.items()] + [
        OpaqueFunction(function=_nodes),
    ])
