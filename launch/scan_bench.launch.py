"""The bench: every scan_ros node as its own process, parameters from config/.

    ros2 launch scan_ros scan_bench.launch.py                     # hardware, namespace /scan
    ros2 launch scan_ros scan_bench.launch.py namespace:=scan2 params_file:=/path/rig.yaml

The same nodes as ``bringup`` (which runs them in one process, on the simulated rig by
default). Each node reads its own section of the parameter file (default
config/real_rig.yaml, installed to share/scan_ros/config). Ctrl-C reaches every process;
each node's own shutdown path leaves the rig safe (servo torque off, setpoints dropped).
"""

from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription

PACKAGE = 'scan_ros'
# executables (console_scripts of setup.py), started in this order
EXECUTABLES = ('tension_node', 'servo_node', 'camera_node', 'model_node',
               'shape_controller_node', 'experiment_node')
PARAMETER_FILES = ('real_rig.yaml',)   # in config/; the first is the default params_file


def generate_launch_description() -> LaunchDescription:
    namespace = LaunchConfiguration('namespace')
    params_file = LaunchConfiguration('params_file')
    log_level = LaunchConfiguration('log_level')
    arguments = [
        DeclareLaunchArgument('namespace', default_value='scan',
                              description='namespace of every node, topic and service'),
        DeclareLaunchArgument(
            'params_file',
            default_value=PathJoinSubstitution(
                [FindPackageShare(PACKAGE), 'config', PARAMETER_FILES[0]]),
            description='ROS parameter file with a section per node'),
        DeclareLaunchArgument('log_level', default_value='info',
                              description='log level of every node'),
    ]
    nodes = [
        Node(package=PACKAGE, executable=name, name=name, namespace=namespace,
             parameters=[params_file], output='screen', emulate_tty=True,
             arguments=['--ros-args', '--log-level', log_level])
        for name in EXECUTABLES
    ]
    return LaunchDescription(arguments + nodes)
