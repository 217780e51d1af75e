# Parameters of the `cbf_filter` node, generated from its parameter schema by
# scripts/generate_parameter_docs.py: edit the schema, not this file.
# Use: ros2 run march_ros filter_node --ros-args --params-file config/cbf_filter.yaml
# Every value is the node's default. A bad value makes configure fail with a log naming the
# parameter and the fix (the node stays up, unconfigured); a bad `ros2 param set` is refused with
# the reason. The filter's behaviour on faults is in docs/faults.md.
cbf_filter:
  ros__parameters:
    # System the filter protects; a grid of another system is refused; empty = the system of
    # the first grid received. Applies at configure.
    system: cruise

    # Parameters of that system as a JSON object (they give the control bounds before any grid
    # arrives). Applies at configure.
    system_params_json: "{}"

    # Lower corner of the plant's disturbance box, one entry per disturbance input; unset
    # (with disturbance_hi) = the box the system declares. A grid refined for a box that does
    # not contain it is refused. Applies at configure.
    # disturbance_lo: [-0.25]    # unset by default

    # Upper corner of the plant's disturbance box (see disturbance_lo). Applies at configure.
    # disturbance_hi: [0.25]    # unset by default

    # Class-K gain of the CBF constraint gradV.(f + g u) >= -gamma (V - margin). Unit: 1/s.
    # Allowed: >= 0. Applies at once.
    gamma: 1.0

    # Diagonal of the QP cost weight, one entry per control; unset = identity. Allowed: > 0.
    # Applies at configure.
    # R_diag: [1.0]    # unset by default

    # A state older than this is stale: the fallback is published (fail-closed). Unit: s.
    # Allowed: > 0. Applies at once.
    state_timeout: 0.5

    # A nominal command received longer ago than this is stale: the fallback command is
    # filtered in its place (the stale nominal is never published). Unit: s. Allowed: > 0.
    # Applies at once.
    nominal_timeout: 0.1

    # Blind fallback control (no grid yet, no gradient); unset = the midpoint of the control
    # bounds. Applies at configure.
    # fallback_command: [0.0]    # unset by default

    # safest = the lookahead planner of docs/filter.md (one-step bang-bang if
    # lookahead_horizon is 0); command = fallback_command. Allowed: one of safest, command.
    # Applies at configure.
    fallback_mode: safest

    # CBF offset: keep V - margin >= 0 (a negative margin would let the state leave the
    # certified kernel). Unit: value units. Allowed: >= 0. Applies at once.
    margin: 0.0

    # Longest time one command can drive the plant from the state it was computed from: the
    # plant's command timeout (how long it keeps the last command when no new one comes) plus
    # its period plus the worst loop latency; the default fits the shipped cruise and
    # quadcopter plants (command_timeout 0.2 s at 100 Hz). Above 0, every command is checked
    # over that hold on the grid's model (the sampled-data condition of docs/filter.md); 0 =
    # the continuous-time constraint only. A hold shorter than the plant's is enough only
    # while the loop never stalls. Unit: s. Allowed: >= 0, <= 1. Applies at once.
    hold_time: 0.23

    # Carry a state measured state_age > 0 s ago to the present on the grid's model with the
    # commands this filter published since, before filtering (a state that arrives late is not
    # what the plant is in now). Where those are not all known (before the first, a command
    # older than hold_time, nothing published) the measured state is used; false = always the
    # measured state. Applies at configure.
    predict_state: true

    # Horizon of the fallback planner (the best bang-bang sequence by min(l, V(T))), used when
    # the QP is infeasible or failed or the state is stale or outside; 0 = one-step bang-bang
    # argmax gradV.g u. Unit: s. Allowed: >= 0. Applies at configure.
    lookahead_horizon: 0.3

    # Constant pieces of each planned bang-bang sequence. Allowed: >= 1, <= 4. Applies at
    # configure.
    lookahead_segments: 3

    # Largest integration step of the planner's prediction; lookahead_horizon / lookahead_dt
    # is at most 100 steps (the planner runs on the command path). Unit: s. Allowed: > 0.
    # Applies at configure.
    lookahead_dt: 0.1

    # Publish on each nominal command, on each state, or on a timer at rate. Allowed: one of
    # nominal, state, timer. Applies at configure.
    trigger: nominal

    # Publishing rate when trigger is timer. Unit: Hz. Allowed: > 0. Applies at configure.
    rate: 100.0

    # Topic of the refined value grid (reliable, transient_local, depth 1). Allowed: not
    # empty. Applies at configure.
    value_grid_topic: value_grid

    # march_ros/State input (state_message state). Allowed: not empty. Applies at configure.
    state_topic: state

    # march_ros/Control nominal input (command_message control). Allowed: not empty. Applies
    # at configure.
    nominal_topic: nominal_command

    # Filtered march_ros/Control output, stamp copied from the state (command_message
    # control). Allowed: not empty. Applies at configure.
    command_topic: safe_command

    # march_ros/FilterStatus, one per command. Allowed: not empty. Applies at configure.
    status_topic: filter_status

    # State input: state (march_ros/State on state_topic) or odometry (nav_msgs/Odometry on
    # odom_topic, mapped by state_fields). Allowed: one of state, odometry. Applies at
    # configure.
    state_message: state

    # nav_msgs/Odometry input (state_message odometry). Allowed: not empty. Applies at
    # configure.
    odom_topic: odom

    # Odometry field of each state axis (state_message odometry): position.x, position.y,
    # position.z, yaw, pitch, roll, linear.x, linear.y, linear.z, angular.x, angular.y,
    # angular.z. Applies at configure.
    state_fields: [position.x, position.y, yaw]

    # Nominal in and command out: control (march_ros/Control on nominal_topic and
    # command_topic), twist or twist_stamped (geometry_msgs on cmd_vel_in_topic and
    # cmd_vel_out_topic). Allowed: one of control, twist, twist_stamped. Applies at configure.
    command_message: control

    # Nominal Twist input (command_message twist, twist_stamped). Allowed: not empty. Applies
    # at configure.
    cmd_vel_in_topic: cmd_vel_nominal

    # Filtered Twist output; fields not in control_fields are 0 (command_message twist,
    # twist_stamped). Allowed: not empty. Applies at configure.
    cmd_vel_out_topic: cmd_vel

    # Twist field of each control entry (command_message twist, twist_stamped): linear.x,
    # linear.y, linear.z, angular.x, angular.y, angular.z. Applies at configure.
    control_fields: [linear.x, angular.z]

    # nav_msgs/OccupancyGrid of the kernel slice at the current heading (latched); empty = not
    # published. Applies at configure.
    kernel_slice_topic: ""

    # header.frame_id of the kernel slice (the frame of the state's x, y). Applies at
    # configure.
    kernel_slice_frame: odom

    # Time between kernel slice messages. Unit: s. Allowed: > 0. Applies at configure.
    kernel_slice_period: 1.0

    # Time between /diagnostics messages (fault counts). Unit: s. Allowed: > 0. Applies at
    # configure.
    diagnostics_period: 1.0

    # Optional .npz value-grid file loaded at configure; a published grid replaces it. Applies
    # at configure.
    grid_file: ""

    # main() configures and activates the node itself; false = wait for a lifecycle manager.
    # Applies at start. Read-only.
    autostart: true

    # rclpy executor that spins the node: single (SingleThreadedExecutor) or multi
    # (MultiThreadedExecutor, 3 threads). Allowed: one of single, multi. Applies at start.
    # Read-only.
    executor: single
