# ROS parameters of the simulated bench, one section per node. '/**/<node>' matches any
# namespace.

/**/servo_node:
  ros__parameters:
    # The simulated rig passes its ServoBus to servo_node in its own process. Against the
    # virtual bench (emulated servos on a pty) use backend: dynamixel and set port to the
    # bench's link.
    backend: sim
    protocol: 1.0
    servo_ids: [1, 2]
    servo_names: [servo_a, servo_b]
    cable_names: [cable_a, cable_b]
    zero_offsets_rad: [3.141592653589793, 3.141592653589793]
    directions: [1, 1]
    rate_hz: 200.0
    spool_radius_m: 0.01
    position_min_rad: -0.5
    position_max_rad: 1.5
    safe_position_rad: 0.0
    tension_limit_n: 10.0
    tension_timeout_s: 0.25
    require_tension: true
    torque_on_start: false
