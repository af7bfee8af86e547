r"""
fusion_node alone with a robot file and a params file: the common case on a robot PC.

    ros2 launch cdpm_fk fusion.launch.py geometry_file:=/etc/cdpm/robot.yaml \
        params_file:=/etc/cdpm/fusion.yaml namespace:=/robot1

The sensors publish ``cable_lengths`` and ``cable_angles`` (in ``namespace``);
remap in the params file's node or here by editing ``remappings``.  Every
argument is validated (cdpm_fk/ros/launch_args.py: the robot file is parsed,
the params file must be a ROS params YAML) before the node starts.
``geometry_file``, if given, overrides the params file's value.
"""

from cdpm_fk.ros.launch_args import FUSION_ARGS, validate
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _nodes(context):
    """Validate every argument, then create the node (none if any is bad)."""
    given = {a.name: LaunchConfiguration(a.name).perform(context) for a in FUSION_ARGS}
    v = validate(FUSION_ARGS, given)
    parameters = [v['params_file']] if v['params_file'] else []
    if given['geometry_file'] or not v['params_file']:
        parameters.append({'geometry_file': v['geometry_file']})
    return [Node(package='cdpm_fk', executable='fusion_node', name='fusion_node',
                 namespace=v['namespace'], output='screen', parameters=parameters,
                 arguments=['--ros-args', '--log-level', v['log_level']])]


def generate_launch_description():
    """Launch fusion_node with a robot file and an optional params file."""
    return LaunchDescription(
        [DeclareLaunchArgument(a.name, default_value=a.default, description=a.description)
         for a in FUSION_ARGS] + [OpaqueFunction(function=_nodes)])
