"""See the predicted shape in RViz, over the tracked one (bench only: rviz2 and
robot_state_publisher are apt packages).

    ros2 launch scan_ros scan_view.launch.py       # next to scan_bench or scan_sim

robot_state_publisher reads the URDF (share/scan_ros/urdf/scan_manipulator.urdf, from
``scan_model urdf``) and turns model/joint_states into TF; RViz
(share/scan_ros/rviz/scan_view.rviz, fixed frame scan_base) shows the RobotModel, the
predicted and the tracked backbone and tip, and the camera frame from /tf_static. The RViz
configuration names the topics under /scan.
"""

from scan_ros.graph_launch import view


def generate_launch_description():
    return view()
