# ROS parameters of the real bench, one section per node (python -m scan_ros.nodes.<node>
# --ros-args --params-file config/real_rig.yaml). '/**/<node>' matches any namespace.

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
    spool_radius_m: 0.01
    position_min_rad: -0.5
    position_max_rad: 1.5
    safe_position_rad: 0.0
    tension_limit_n: 10.0
    tension_timeout_s: 0.25
    loaded_tension_n: 0.2
    require_tension: true
    torque_on_start: false
