"""The simulated bench as the same graph as the real one: every node its own process.

    ros2 launch scan_ros scan_sim.launch.py                 # config/virtual_bench.yaml, /scan
    ros2 launch scan_ros scan_sim.launch.py params_file:=/path/virtual_bench.yaml

The virtual bench (sim_rig_node with ``virtual_bench: true``) exposes the emulated servo
bus and load-cell displays on ptys under ./scan_virtual_bench/ (relative to where you
launch), publishes the simulated camera on camera/image_raw and applies sim/tip_wrench;
servo_node, tension_node and camera_node run their real backends against it. The nodes
come from scan_ros/graph.py (rig ``virtual_bench``), the table ``bringup --processes``
starts too. Ctrl-C: servo_node turns torque off, the virtual bench keeps its devices up
until it has.
"""

from scan_ros.graph_launch import node_graph


def generate_launch_description():
    return node_graph('virtual_bench')
