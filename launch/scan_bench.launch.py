"""The bench: every scan_ros node as its own process, parameters from config/.

    ros2 launch scan_ros scan_bench.launch.py                     # hardware, namespace /scan
    ros2 launch scan_ros scan_bench.launch.py namespace:=scan2 params_file:=/path/rig.yaml

The nodes come from the table in scan_ros/graph.py (rig ``hardware``), the same that
``bringup --processes --params-file config/real_rig.yaml`` starts. Each node reads its own
section of the parameter file (default config/real_rig.yaml, installed to
share/scan_ros/config). Ctrl-C reaches every process; each node's own shutdown path leaves
the rig safe (servo torque off, setpoints dropped).
"""

from scan_ros.graph_launch import node_graph


def generate_launch_description():
    return node_graph('hardware')
