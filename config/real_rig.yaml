# Parameters of the real bench. One section per node; keep edits inside your node's section.

# --- tension_node (owner: load cells; docs/interfaces.md "tension_node") ---
/**/tension_node:
  ros__parameters:
    backend: serial
    channels: [cable_a, cable_b]
    # The AT8300 display's protocol is undocumented: run tension_probe --port /dev/ttyUSB1
    # (each display's port) and copy the block it prints: format, baud, parity, unit,
    # checksum (modbus_* for a polled display).
    ports: [/dev/ttyUSB1, /dev/ttyUSB2]   # better: /dev/serial/by-id/usb-...-if00-port0
    baud: 9600
    parity: none
    stop_bits: 1
    format: ascii_line
    checksum: none
    unit: kg          # quote 'N' if the display shows newtons (YAML reads N as false)
    scale: [1.0, 1.0]
    offset_n: [0.0, 0.0]
    modbus_slave_ids: [1, 2]
    modbus_registers: [0, 0]
    modbus_function: 3
    modbus_value_type: int32
    modbus_word_order: ABCD
    modbus_decimals: 2
    poll_hz: 20.0
    response_timeout_s: 0.1
    template_frames: 10      # frames in a row before a frame layout is trusted
    max_rate_n_s: 50.0       # servo speed limit x spool radius x cable stiffness, with margin
    confirm: jumps           # changes: only for a display that sends each value twice
    frame_timeout_s: 1.0
    reconnect_min_s: 0.5
    reconnect_max_s: 5.0
    stale_after_s: 0.5
# --- end of tension_node ---

# --- camera_node (owner: camera; docs/interfaces.md "camera_node") ---
/**/camera_node:
  ros__parameters:
    source: v4l2
    # the MOKOSE UC30's modes are unconfirmed: check v4l2-ctl -d /dev/video0 --list-formats-ext
    # and watch the camera status for "camera mode differs from the request"
    device: /dev/video0         # better: /dev/v4l/by-id/usb-...-video-index0
    width: 1280
    height: 720
    fps: 30.0
    pixel_format: MJPG
    # write it with camera_calibrate (see docs/interfaces.md) and put its absolute path here;
    # until then the node captures but reports "no calibration" and publishes no tip
    calibration_file: ''
    marker_color: none          # set to the bead's colour if the tip carries one
    marker_shape: flat          # dot: painted on the tube; bead: a ball on the tip's axis
    marker_camera_distance_m: 0.0   # lens to bending plane, for a dot without intrinsics
    foreground: auto            # darker, brighter or another hue; dark: only a darker tube
    whole_curve_fit: true       # frames no walk tracks: fit the whole tube (costs time)
    manipulator_length_m: 0.038
    base_z_m: 0.005
    publish_debug_image: false
# --- end of camera_node ---

# --- bringup and experiment_node (owner: experiments; docs/interfaces.md "experiment_node") ---
# bringup --params-file config/real_rig.yaml: every node opens its real device.
bringup:
  ros__parameters:
    rig: hardware
    threads: 1                  # experiment_node's executor (see bringup)

/**/experiment_node:
  ros__parameters:
    rig: bench                  # stiffness forces: prompt the operator, wait for experiment/confirm
    protocol: free_bending
    output_dir: ''              # '' = $SCAN_RUNS_DIR or ./scan_runs
    # the paper's protocols (defaults): 0 -> 4 N by 0.5 N three times; 0.1 - 0.4 N lateral
    tension_max_n: 4.0
    tension_step_n: 0.5
    cycles: 3
    stiffness_tensions_n: [0.0, 2.0]
    # real load cells and camera are noisier and slower than the simulation: longer windows
    settle_window_s: 1.0
    min_dwell_s: 1.0
    settle_timeout_s: 30.0
    tension_tolerance_n: 0.08
    tension_spread_n: 0.1
    tip_tolerance_m: 0.0003
    tension_rate_n_s: 1.0
    approach_band_n: 0.2
    approach_rate_n_s: 0.3
    ready_timeout_s: 30.0
    confirm_timeout_s: 0.0      # wait for the operator as long as it takes
# --- end of bringup and experiment_node ---

# --- servo_node (owner: servos; docs/interfaces.md "servo_node") ---
/**/servo_node:
  ros__parameters:
    backend: dynamixel
    # Prefer the adapter's stable name: ls /dev/serial/by-id/ (a U2D2 shows up as
    # usb-FTDI_USB__-__Serial_Converter_<serial>-if00-port0).
    port: /dev/ttyUSB0
    baud_rate: 1000000
    protocol: 1.0               # stock MX-28 firmware; 2.0 after a MX-28(2.0) firmware recovery
    servo_ids: [1, 2]
    servo_names: [servo_a, servo_b]
    cable_names: [cable_a, cable_b]
    # Measure on the rig: the raw angle (count x 2 pi / 4096) at which each cable is just
    # slack, and the sign that pulls it in.
    zero_offsets_rad: [3.141592653589793, 3.141592653589793]
    directions: [1, 1]
    return_delay_s: 0.0
    rate_hz: 200.0
    state_rate_hz: 50.0         # servo/joint_states and cable/displacement (not every cycle)
    spool_radius_m: 0.01
    position_min_rad: -0.5
    position_max_rad: 1.5
    safe_position_rad: 0.0
    tension_limit_n: 10.0
    tension_timeout_s: 0.25
    loaded_tension_n: 0.2
    require_tension: true
    torque_on_start: false
    # what the servos enforce by themselves (docs/interfaces.md "servo_node"): their own
    # speed limit, and on protocol 2.0 the bus watchdog that stops them when this PC goes
    # silent (killed process, USB cable pulled); protocol 1.0 has no watchdog
    speed_limit_rad_s: 1.5
    bus_watchdog_s: 0.1
    late_cycle_factor: 2.0
# --- end of servo_node ---

# --- shape_controller_node (owner: shape control; docs/interfaces.md "shape_controller_node") ---
# Idle until a goal arrives on bending/goal or tip/goal; then it sends tension setpoints.
# The real camera and load cells are slower and noisier than the simulation: slower steps,
# a longer settle window and tip timeout.
/**/shape_controller_node:
  ros__parameters:
    max_tension_n: 9.0          # below servo_node's tension_limit_n (10 N)
    pretension_n: 0.0
    rate_hz: 25.0
    angle_rate_rad_s: 1.0
    settle_window_s: 0.5
    tip_timeout_s: 0.5
    feedback: true
    estimate: true
# --- end of shape_controller_node ---
