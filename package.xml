<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>scan_ros</name>
  <version>0.1.0</version>
  <description>
    Bench software for the SCAN (steerable cross-axis notched) continuum manipulator:
    Dynamixel servo and load-cell drivers, camera tip tracking, the paper's static model,
    a simulated rig and the paper's experiments.
  </description>
  <maintainer email="scan-bench@example.org">SCAN bench team</maintainer>
  <license>Apache-2.0</license>

  <!-- Every key resolves in ros/rosdistro (jazzy/distribution.yaml, rosdep/base.yaml,
       rosdep/python.yaml): test/data/rosdep_keys.yaml, made by scripts/rosdep_keys.py, and
       test/test_package_dependencies.py check that, and that every import is declared. -->

  <!-- the robot model and TF (scan_view.launch.py, camera_node's /tf_static): bench only -->
  <exec_depend>robot_state_publisher</exec_depend>
  <exec_depend>rviz2</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>dynamixel_sdk</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- pip package (no Ubuntu package); it installs mcap as well -->
  <exec_depend>mcap-ros2-support</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
