"""Topic, service and frame names of the whole package (documented in docs/interfaces.md).

Names are relative, so every node lives under one namespace: ``/scan`` by default
(``DEFAULT_NAMESPACE``), changed with ``--ros-args -r __ns:=/other`` or the bringup's
``namespace`` argument. Only /diagnostics is absolute, as diagnostic aggregators expect.
Other lab stacks subscribe to these: keep them stable.
"""

DEFAULT_NAMESPACE = 'scan'

# frames
BASE_FRAME = 'scan_base'  # manipulator base; z along the straight manipulator, x = bend of cable a
CAMERA_FRAME = 'scan_camera_optical'  # camera_node's /tf_static child of scan_base (calibration)
TIP_FRAME = 'scan_tip'    # the URDF's tip link (robot_state_publisher from model/joint_states)
TF_STATIC = '/tf_static'  # tf2_msgs/TFMessage, transient local

# cables: the model's and every node's channel names (cable a bends toward +x, b toward -x)
CABLE_NAMES = ('cable_a', 'cable_b')

# tension_node
TENSION = 'cable/tension'                 # sensor_msgs/JointState, effort = tension [N]
TENSION_TARE = 'cable/tare'               # std_srvs/Trigger

# servo_node
SERVO_STATE = 'servo/joint_states'        # sensor_msgs/JointState: shaft angle, speed, torque
CABLE_STATE = 'cable/displacement'        # sensor_msgs/JointState: cable pulled [m], speed [m/s]
SERVO_COMMAND = 'servo/command'           # sensor_msgs/JointState: position = shaft angle [rad]
CABLE_COMMAND = 'cable/command'           # sensor_msgs/JointState: position = cable pulled [m]
TENSION_SETPOINT = 'cable/tension_setpoint'  # sensor_msgs/JointState: effort = setpoint [N]
SERVO_TORQUE = 'servo/enable_torque'      # std_srvs/SetBool
SERVO_STOP = 'servo/stop'                 # std_srvs/Trigger: hold position, drop setpoints
SERVO_CLEAR_ERROR = 'servo/clear_error'   # std_srvs/Trigger: acknowledge a servo fault
SERVO_RELEASE = 'servo/release'           # std_srvs/Trigger: back off to the safe position

# model_node
MODEL_TIP = 'model/tip'                   # geometry_msgs/PointStamped [m]
MODEL_FRAMES = 'model/joint_frames'       # geometry_msgs/PoseArray
MODEL_PATH = 'model/backbone'             # nav_msgs/Path
MODEL_MARKERS = 'model/markers'           # visualization_msgs/MarkerArray
MODEL_JOINT_ANGLES = 'model/joint_angles'  # sensor_msgs/JointState, position = angle [rad]
MODEL_JOINT_STATES = 'model/joint_states'  # sensor_msgs/JointState of the URDF's joints
MODEL_STRAIN = 'model/peak_strain'        # std_msgs/Float64MultiArray, one per joint [-]
MODEL_TIP_WRENCH = 'model/tip_wrench'     # geometry_msgs/WrenchStamped (input), base frame

# camera_node
CAMERA_IMAGE = 'camera/image_raw'         # sensor_msgs/Image (input when source = topic)
CAMERA_TIP = 'camera/tip'                 # geometry_msgs/PointStamped [m], base frame
CAMERA_BACKBONE = 'camera/backbone'       # nav_msgs/Path [m], base frame
CAMERA_TIP_ERROR = 'camera/tip_error'     # geometry_msgs/Vector3Stamped: measured - predicted
CAMERA_DEBUG_IMAGE = 'camera/debug_image/compressed'  # sensor_msgs/CompressedImage

# simulated rig
SIM_TIP_WRENCH = 'sim/tip_wrench'         # geometry_msgs/WrenchStamped: force applied by the rig
SIM_TIP = 'sim/tip'                       # geometry_msgs/PoseStamped: the true tip (world state)

# shape_controller_node
BENDING_GOAL = 'bending/goal'             # std_msgs/Float64: bending angle goal [rad]
TIP_GOAL = 'tip/goal'                     # geometry_msgs/PointStamped: tip goal [m], base frame
SHAPE_STATUS = 'shape_controller/status'  # std_msgs/String (JSON: mode, goal, error, ...)
SHAPE_FEEDBACK = 'shape_controller/enable_feedback'  # std_srvs/SetBool: closed loop or not
SHAPE_STOP = 'shape_controller/stop'      # std_srvs/Trigger: drop the goal, send nothing
SHAPE_RESET = 'shape_controller/reset'    # std_srvs/Trigger: stop, back to the nominal model

# experiment_node
EXPERIMENT_STATUS = 'experiment/status'   # std_msgs/String (JSON: protocol, step, of, eta_s)
EXPERIMENT_START = 'experiment/start'     # std_srvs/Trigger
EXPERIMENT_ABORT = 'experiment/abort'     # std_srvs/Trigger
EXPERIMENT_CONFIRM = 'experiment/confirm'  # std_srvs/Trigger: operator has set the stage
EXPERIMENT_PROMPT = 'experiment/prompt'   # std_msgs/String: what the operator must do

DIAGNOSTICS = '/diagnostics'              # diagnostic_msgs/DiagnosticArray
