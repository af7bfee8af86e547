r"""
Simulated robot + fusion + robot_localization's ekf_node: a smoothed pose and TF.

    sudo apt install ros-jazzy-robot-localization
    ros2 launch cdpm_fk ekf.launch.py [geometry_file:=...] [ekf_params_file:=...]

ekf_node (config/ekf.yaml: two_d_mode, ``pose0`` = fusion_node's ``pose`` with x,
y and yaw, a Mahalanobis rejection threshold) publishes ``odometry/filtered``
and the TF ``cdpm_base -> cdpm_platform``.  The frames in config/ekf.yaml match
the default robot's ``frame_id`` and fusion_node's ``child_frame_id``; change
both with another robot file.  Arguments are validated before any node starts
(cdpm_fk/ros/launch_args.py).
"""

import os

from ament_index_python.packages import get_package_share_directory
from cdpm_fk.ros.launch_args import EKF_ARGS, validate
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _nodes(context):
    """Validate every argument, then create the nodes (none if any is bad)."""
    v = validate(EKF_ARGS, {a.name: LaunchConfiguration(a.name).perform(context)
                            for a in EKF_ARGS})
    ekf_params = v['ekf_params_file'] or os.path.join(
        get_package_share_directory('cdpm_fk'), 'config', 'ekf.yaml')
    robot = {'geometry_file': v['geometry_file']}
    ns = v['namespace']
    sim = Node(package='cdpm_fk', executable='sim_sensor_node', name='sim_sensor_node',
               namespace=ns, output='screen',
               parameters=[dict(robot, rate_hz=v['rate_hz'], trajectory=v['trajectory'],
                                seed=v['seed'], faults=v['faults'])])
    fusion = Node(package='cdpm_fk', executable='fusion_node', name='fusion_node',
                  namespace=ns, output='screen',
                  parameters=[dict(robot, use_filter=v['use_filter'])])
    ekf = Node(package='robot_localization', executable='ekf_node', name='ekf_filter_node',
               namespace=ns, output='screen', parameters=[ekf_params])
    return [fusion, ekf, sim]


def generate_launch_description():
    """Launch sim_sensor_node, fusion_node and ekf_node (robot_localization)."""
    return LaunchDescription(
        [DeclareLaunchArgument(a.name, default_value=a.default, description=a.description)
         for a in EKF_ARGS] + [OpaqueFunction(function=_nodes)])
