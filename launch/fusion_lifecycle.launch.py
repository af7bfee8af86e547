r"""
fusion_lifecycle_node with managed bringup: configure, then activate once inactive.

    ros2 launch cdpm_fk fusion_lifecycle.launch.py geometry_file:=/etc/cdpm/robot.yaml \
        params_file:=/etc/cdpm/fusion.yaml [namespace:=/robot1] [autostart:=true]

With ``autostart:=false`` the node waits unconfigured for a lifecycle manager
(``ros2 lifecycle set <node> configure``).  A configure that fails (a bad robot
file) leaves it unconfigured with the reason logged; activate is not sent.
Arguments are validated before the node starts (cdpm_fk/ros/launch_args.py).
"""

from cdpm_fk.ros.launch_args import FUSION_ARGS, LaunchArg, validate
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction
from launch.actions import RegisterEventHandler
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

ARGS = FUSION_ARGS + (LaunchArg('autostart', 'bool', 'true',
                                'Configure and activate at start-up'),)


def _nodes(context):
    """Validate every argument, then create the node and its bringup (none if bad)."""
    given = {a.name: LaunchConfiguration(a.name).perform(context) for a in ARGS}
    v = validate(ARGS, given)
    parameters = [v['params_file']] if v['params_file'] else []
    if given['geometry_file'] or not v['params_file']:
        parameters.append({'geometry_file': v['geometry_file']})
    node = LifecycleNode(package='cdpm_fk', executable='fusion_lifecycle_node',
                         name='fusion_lifecycle_node', namespace=v['namespace'],
                         output='screen', parameters=parameters,
                         arguments=['--ros-args', '--log-level', v['log_level']])
    if not v['autostart']:
        return [node]
    configure = EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                            transition_id=Transition.TRANSITION_CONFIGURE))
    activate = RegisterEventHandler(OnStateTransition(
        target_lifecycle_node=node, start_state='configuring', goal_state='inactive',
        entities=[EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                              transition_id=Transition.TRANSITION_ACTIVATE))]))
    return [activate, node, configure]


def generate_launch_description():
    """Launch fusion_lifecycle_node and bring it up (configure, activate)."""
    return LaunchDescription(
        [DeclareLaunchArgument(a.name, default_value=a.default, description=a.description)
         for a in ARGS] + [OpaqueFunction(function=_nodes)])
