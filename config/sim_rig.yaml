# Parameters of the simulated bench. One section per node; keep edits inside your node's section.

# --- tension_node (owner: load cells; docs/interfaces.md "tension_node") ---
/**/tension_node:
  ros__parameters:
    # in-process: the simulated rig injects its sensor (backend sim); on the virtual bench
    # the node runs with backend serial against the emulated displays instead
    backend: sim
    channels: [cable_a, cable_b]
    stale_after_s: 0.5
# --- end of tension_node ---

# --- simulated rig (owner: sim rig; docs/interfaces.md "Simulated rig") ---
# The world behind every simulated device: read by the in-process sim backends
# (scan_ros.hardware.sim) and by the virtual_bench executable. Cables in the order
# cable_a, cable_b; servo i pulls cable i.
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

# The emulated devices of the virtual_bench executable.
virtual_bench:
  ros__parameters:
    protocol: 1
    baud: 1000000
    return_delay_us: 0
    loadcell_format: ascii_line
    loadcell_rate_hz: 50.0
    loadcell_unit: kg
    link_dir: ''
    ports_file: ''
# --- end of simulated rig ---

# --- camera_node (owner: camera; docs/interfaces.md "camera_node") ---
/**/camera_node:
  ros__parameters:
    # in-process the simulated rig passes its shape_source; the camera renders that shape
    source: sim
    width: 1280
    height: 720
    fps: 30.0
    marker_color: red           # the sim draws the bead in this colour
    marker_shape: flat          # ... as a flat disc over the tube, seen whole
    whole_curve_fit: true       # markerless frames no walk tracks: fit the whole tube
    sim_field_of_view_m: 0.12
    sim_distance_m: 0.25
    sim_centre_z_m: 0.019
    sim_noise_std: 3.0
    sim_blur_sigma_px: 0.8
    sim_lighting_variation: 0.05
    publish_debug_image: false
# --- end of camera_node ---

# --- bringup and experiment_node (owner: experiments; docs/interfaces.md "experiment_node") ---
# bringup: this file describes the simulated rig, so bringup builds one SimulatedRig (the
# sim section) for the servo, tension and camera nodes of its process.
bringup:
  ros__parameters:
    rig: sim
    threads: 1                  # experiment_node's executor (see bringup)

/**/experiment_node:
  ros__parameters:
    rig: sim                    # tip forces through sim/tip_wrench
    protocol: free_bending
    output_dir: ''              # '' = $SCAN_RUNS_DIR or ./scan_runs
    # the simulated rig's noise is known (5 mN load cells, sub-pixel camera): short windows
    settle_window_s: 0.35
    min_dwell_s: 0.3
    settle_timeout_s: 8.0
    tension_tolerance_n: 0.05
    tension_spread_n: 0.06
    tip_tolerance_m: 0.0003
    tension_rate_n_s: 2.0
    approach_band_n: 0.2
    approach_rate_n_s: 0.5
    ready_timeout_s: 20.0
# --- end of bringup and experiment_node ---

# --- servo_node (owner: servos; docs/interfaces.md "servo_node") ---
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
    state_rate_hz: 50.0         # servo/joint_states and cable/displacement (not every cycle)
    spool_radius_m: 0.01
    position_min_rad: -0.5
    position_max_rad: 1.5
    safe_position_rad: 0.0
    tension_limit_n: 10.0
    tension_timeout_s: 0.25
    require_tension: true
    torque_on_start: false
    speed_limit_rad_s: 1.5      # the servos' own limit (the simulated servos keep it too)
    bus_watchdog_s: 0.1         # protocol 2.0 only (the virtual bench's emulator has it)
    late_cycle_factor: 2.0
# --- end of servo_node ---

# --- shape_controller_node (owner: shape control; docs/interfaces.md "shape_controller_node") ---
# Idle until a goal arrives on bending/goal or tip/goal; then it sends tension setpoints.
/**/shape_controller_node:
  ros__parameters:
    max_tension_n: 9.0          # below servo_node's tension_limit_n (10 N)
    pretension_n: 0.0
    rate_hz: 25.0
    feedback: true
    estimate: true
# --- end of shape_controller_node ---
