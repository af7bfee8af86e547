r"""
Simulated robot + fusion + accuracy monitor, for machines with ROS 2 installed.

    ros2 launch cdpm_fk sim.launch.py
    ros2 launch cdpm_fk sim.launch.py geometry_file:=/path/robot.yaml rate_hz:=500.0 \
        faults:='stuck angles cable_2 start_s=5 end_s=10' namespace:=/robot2

Every argument is typed and validated (cdpm_fk/ros/launch_args.py) before any
node starts: ``rate_hz:=abc`` ends the launch with one line naming the argument
and starts nothing.  Defaults are the nodes' own (``ros2 run`` gives the same).
``ros2 launch cdpm_fk sim.launch.py --show-args`` lists them.

Without ROS 2 (the venv path), ``make demo`` runs the same three nodes as child
processes (cdpm_fk/tools/demo.py) and prints the final table.
"""

from cdpm_fk.ros.launch_args import SIM_ARGS, validate
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _nodes(context):
    """Validate every argument, then create the nodes (none if any is bad)."""
    v = validate(SIM_ARGS, {a.name: LaunchConfiguration(a.name).perform(context)
                            for a in SIM_ARGS})
    robot = {'geometry_file': v['geometry_file']}
    ns = v['namespace']
    sim = Node(package='cdpm_fk', executable='sim_sensor_node', name='sim_sensor_node',
               namespace=ns, output='screen',
               parameters=[dict(robot, rate_hz=v['rate_hz'], trajectory=v['trajectory'],
                                seed=v['seed'], faults=v['faults'],
                                publish_markers=v['publish_markers'])])
    fusion = Node(package='cdpm_fk', executable='fusion_node', name='fusion_node',
                  namespace=ns, output='screen',
                  parameters=[dict(robot, use_filter=v['use_filter'])])
    monitor = Node(package='cdpm_fk', executable='accuracy_monitor', name='accuracy_monitor',
                   namespace=ns, output='screen', parameters=[robot])
    return [fusion, monitor, sim]


def generate_launch_description():
    """Launch sim_sensor_node, fusion_node and accuracy_monitor on one robot YAML."""
    return LaunchDescription(
        [DeclareLaunchArgument(a.name, default_value=a.default, description=a.description)
         for a in SIM_ARGS] + [OpaqueFunction(function=_nodes)])
