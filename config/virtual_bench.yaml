# Parameters of the virtual bench: the simulated rig in its own process behind emulated
# devices, every node in its own process talking only over DDS (and to the devices over
# their ptys), like the real bench:
#   ros2 launch scan_ros scan_sim.launch.py          (or: bringup --processes)
# The device links are relative paths: every process must start in the same working
# directory (the launch file and bringup --processes start them all in theirs); the
# virtual bench creates scan_virtual_bench/ there and removes its links when it stops.

# --- the virtual bench (sim_rig_node with virtual_bench: true; docs/interfaces.md
#     "sim_rig_node", "Simulated rig", "virtual_bench") ---
/**/sim_rig_node:
  ros__parameters:
    virtual_bench: true          # config_file: the launch file and bringup pass this file
    publish_camera: true         # the simulated camera on camera/image_raw
    max_tip_force_n: 2.0
    torque_off_grace_s: 3.0

# The world behind the devices: the same as config/sim_rig.yaml's (a test keeps them equal).
sim:
  ros__parameters:
    servo_ids: [1, 2]
    spool_radius_m: 0.01
    servo_max_speed_rad_s: 5.76        # MX-28 no-load 55 rpm at 12 V
    servo_position_gain_per_s: 80.0
    servo_initial_rad: [0.0, 0.0]
    servo_stall_torque_nm: 2.5
    supply_voltage_v: 12.0
    temperature_c: 38.0
    cable_slack_m: [0.0, 0.0]          # 0 rad on the shaft = cable just taut
    cable_stiffness_n_per_m: 3000.0    # 0.1 mm steel cable, ~0.5 m spool to anchor
    tension_noise_n: 0.005
    tension_offset_n: [0.0, 0.0]
    noise_seed: 0
    model_file: ''                     # the shipped config/scan_manipulator.yaml
    youngs_modulus_pa: 0.0             # > 0: the world's true E differs from the nominal
    friction_coefficient: -1.0         # >= 0: the world's true knot friction
    tip_force_n: [0.0, 0.0, 0.0]
    solve_tolerance_m: 1.0e-7
    resolve_threshold_m: 5.0e-8
    reversal_threshold_m: 1.0e-7
    display_rate_hz: 50.0

# The emulated devices and the simulated camera.
virtual_bench:
  ros__parameters:
    protocol: 1
    baud: 1000000
    return_delay_us: 0
    loadcell_format: ascii_line
    loadcell_rate_hz: 50.0
    loadcell_unit: kg
    link_dir: scan_virtual_bench       # servo_bus, cable_a, cable_b, camera_calibration.yaml
    ports_file: ''
    camera_width: 640                  # frames cross DDS: smaller than the in-process sim's
    camera_height: 480
    camera_fps: 30.0
    camera_marker_color: red
    camera_marker_diameter_m: 0.0035
    camera_calibration_file: ''        # = scan_virtual_bench/camera_calibration.yaml
    sim_field_of_view_m: 0.12
    sim_distance_m: 0.25
    sim_centre_z_m: 0.019
    sim_noise_std: 3.0
    sim_blur_sigma_px: 0.8
    sim_lighting_variation: 0.05
# --- end of the virtual bench ---

# --- tension_node: the real serial backend on the emulated displays ---
/**/tension_node:
  ros__parameters:
    backend: serial
    channels: [cable_a, cable_b]
    ports: [scan_virtual_bench/cable_a, scan_virtual_bench/cable_b]
    baud: 9600
    format: ascii_line
    unit: kg
    stale_after_s: 0.5
# --- end of tension_node ---

# --- servo_node: the real Dynamixel backend on the emulated bus ---
/**/servo_node:
  ros__parameters:
    backend: dynamixel
    port: scan_virtual_bench/servo_bus
    baud_rate: 1000000
    protocol: 1.0
    servo_ids: [1, 2]
    servo_names: [servo_a, servo_b]
    cable_names: [cable_a, cable_b]
    zero_offsets_rad: [3.141592653589793, 3.141592653589793]
    directions: [1, 1]
    rate_hz: 200.0
    state_rate_hz: 50.0         # servo/joint_states and cable/displacement (not every cycle)
    spool_radius_m: 0.01
    position_min_rad: -0.5
    position_max_rad: 1.5
    safe_position_rad: 0.0
    tension_limit_n: 10.0
    tension_timeout_s: 0.25
    require_tension: true
    torque_on_start: false
# --- end of servo_node ---

# --- camera_node: frames from camera/image_raw, the virtual bench's calibration ---
/**/camera_node:
  ros__parameters:
    source: topic
    calibration_file: scan_virtual_bench/camera_calibration.yaml
    width: 640
    height: 480
    marker_color: red           # the virtual bench draws the bead in this colour
    publish_debug_image: false
# --- end of camera_node ---

# --- model_node ---
/**/model_node:
  ros__parameters:
    model_file: ''              # the shipped config/scan_manipulator.yaml
# --- end of model_node ---

# --- shape_controller_node ---
# Idle until a goal arrives on bending/goal or tip/goal; then it sends tension setpoints.
/**/shape_controller_node:
  ros__parameters:
    max_tension_n: 9.0          # below servo_node's tension_limit_n (10 N)
    pretension_n: 0.0
    rate_hz: 25.0
    feedback: true
    estimate: true
# --- end of shape_controller_node ---

# --- bringup and experiment_node ---
bringup:
  ros__parameters:
    rig: virtual_bench          # every node its own process: bringup --processes

/**/experiment_node:
  ros__parameters:
    rig: sim                    # tip forces through sim/tip_wrench (the virtual bench's stage)
    protocol: free_bending
    output_dir: ''              # '' = $SCAN_RUNS_DIR or ./scan_runs
    settle_window_s: 0.35
    min_dwell_s: 0.3
    settle_timeout_s: 8.0
    tension_tolerance_n: 0.05
    tension_spread_n: 0.06
    tip_tolerance_m: 0.0003
    tension_rate_n_s: 2.0
    approach_band_n: 0.2
    approach_rate_n_s: 0.5
    ready_timeout_s: 30.0       # processes start one after the other on a busy machine
# --- end of bringup and experiment_node ---
