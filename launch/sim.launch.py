r"""
Simulated robot + fusion + accuracy monitor, for machines with ROS 2 installed.

    ros2 launch cdpm_fk sim.launch.py
    ros2 launch cdpm_fk sim.launch.py geometry_file:=/path/robot.yaml rate_hz:=500.0 \
        faults:='stuck angles cable_2 start_s=5 end_s=10'

Without ROS 2 (the venv path), ``make demo`` runs the same three nodes as child
processes (cdpm_fk/tools/demo.py) and prints the final table.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare


def generate_launch_description():
    """Launch sim_sensor_node, fusion_node and accuracy_monitor on one robot YAML."""
    default_robot = PathJoinSubstitution(
        [FindPackageShare('cdpm_fk'), 'config', 'default_robot.yaml'])
    args = [
        DeclareLaunchArgument('geometry_file', default_value=default_robot,
                              description='Robot YAML shared by the three nodes'),
        DeclareLaunchArgument('rate_hz', default_value='200.0',
                              description='Simulated sensor rate [Hz]'),
        DeclareLaunchArgument('trajectory', default_value='lissajous',
                              description='Trajectory "<kind> key=value ..." '
                                          '(docs/simulation.md)'),
        DeclareLaunchArgument('seed', default_value='1', description='Simulator seed'),
        DeclareLaunchArgument('faults', default_value='',
                              description='Faults separated by ";" (docs/simulation.md)'),
        DeclareLaunchArgument('publish_markers', default_value='true',
                              description='MarkerArray of anchors, cables and platform'),
    ]
    geometry_file = ParameterValue(LaunchConfiguration('geometry_file'), value_type=str)
    sim = Node(
        package='cdpm_fk', executable='sim_sensor_node', name='sim_sensor_node',
        output='screen',
        parameters=[{
            'geometry_file': geometry_file,
            'rate_hz': ParameterValue(LaunchConfiguration('rate_hz'), value_type=float),
            'trajectory': ParameterValue(LaunchConfiguration('trajectory'), value_type=str),
            'seed': ParameterValue(LaunchConfiguration('seed'), value_type=int),
            'faults': ParameterValue(LaunchConfiguration('faults'), value_type=str),
            'publish_markers': ParameterValue(LaunchConfiguration('publish_markers'),
                                              value_type=bool),
        }])
    fusion = Node(package='cdpm_fk', executable='fusion_node', name='fusion_node',
                  output='screen', parameters=[{'geometry_file': geometry_file}])
    monitor = Node(package='cdpm_fk', executable='accuracy_monitor', name='accuracy_monitor',
                   output='screen', parameters=[{'geometry_file': geometry_file}])
    return LaunchDescription(args + [fusion, monitor, sim])
