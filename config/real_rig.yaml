# Parameters of the real bench. One section per node; keep edits inside your node's section.

# --- tension_node (owner: load cells; docs/interfaces.md "tension_node") ---
/**/tension_node:
  ros__parameters:
    backend: serial
    channels: [cable_a, cable_b]
    # The AT8300 display's protocol is undocumented: sniff the port first
    # (stty -F /dev/ttyUSB1 9600 raw; xxd /dev/ttyUSB1) and set format, unit and baud to
    # what it sends. Silence means a polled display: try format modbus_rtu.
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
    foreground: dark            # the nitinol tube on a light background
    manipulator_length_m: 0.038
    base_z_m: 0.005
    publish_debug_image: false
# --- end of camera_node ---
