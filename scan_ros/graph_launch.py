"""Launch descriptions of the graphs in :mod:`scan_ros.graph`, for launch/*.launch.py.

Imports the launch packages (the bench's apt ROS has them; the development environment
does not, so the tests load this module with stand-ins that record what it builds). The
nodes, their order and their parameters come from the table; :func:`node_graph` and
:mod:`scan_ros.nodes.process_bringup` give each node the same parameter file, namespace and
extra parameters. A node that exits ends the launch (as it ends ``bringup --processes``).
"""

from __future__ import annotations

from launch.actions import DeclareLaunchArgument, Shutdown
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription
from scan_ros import graph, names


def _namespace_argument() -> DeclareLaunchArgument:
    return DeclareLaunchArgument('namespace', default_value=names.DEFAULT_NAMESPACE,
                                 description='namespace of every node, topic and service')


def node_graph(rig: str) -> LaunchDescription:
    """Every node of ``rig``'s graph, each its own process, from one parameter file."""
    namespace = LaunchConfiguration('namespace')
    params_file = LaunchConfiguration('params_file')
    log_level = LaunchConfiguration('log_level')
    arguments = [
        _namespace_argument(),
        DeclareLaunchArgument(
            'params_file',
            default_value=PathJoinSubstitution(
                [FindPackageShare(graph.PACKAGE), 'config', graph.PARAMETER_FILES[rig]]),
            description='ROS parameter file with a section per node'),
        DeclareLaunchArgument('log_level', default_value='info',
                              description='log level of every node'),
    ]
    nodes = []
    for spec in graph.graph(rig):
        parameters: list = [params_file]
        if spec.params_file_parameter:
            parameters.append({spec.params_file_parameter: params_file})
        nodes.append(Node(package=spec.package, executable=spec.executable, name=spec.name,
                          namespace=namespace, parameters=parameters,
                          remappings=list(spec.remappings), output='screen', emulate_tty=True,
                          arguments=['--ros-args', '--log-level', log_level],
                          on_exit=Shutdown(reason=f'{spec.name} exited')))
    return LaunchDescription(arguments + nodes)


def view() -> LaunchDescription:
    """robot_state_publisher (the URDF, model/joint_states -> TF) and RViz."""
    namespace = LaunchConfiguration('namespace')
    rsp, rviz = graph.ROBOT_STATE_PUBLISHER, graph.RVIZ
    urdf = graph.share_file(graph.URDF_FILE).read_text(encoding='utf-8')
    return LaunchDescription([
        _namespace_argument(),
        Node(package=rsp.package, executable=rsp.executable, name=rsp.name,
             namespace=namespace, parameters=[{'robot_description': urdf}],
             remappings=list(rsp.remappings), output='screen'),
        Node(package=rviz.package, executable=rviz.executable, name=rviz.name,
             arguments=['-d', str(graph.share_file(graph.RVIZ_FILE))], output='screen'),
    ])
