# Parameters of the cbf_filter lifecycle node (march_ros/nodes/filter_node.py).
# Use: ros2 run march_ros filter_node --ros-args --params-file config/cbf_filter.yaml
cbf_filter:
  ros__parameters:
    system: cruise                 # system the filter protects; grids of another system are refused
    system_params_json: "{}"       # that system's parameters as JSON (control bounds before any grid arrives)
    gamma: 1.0                     # [1/s] class-K gain: gradV.(f + g u) >= -gamma (V - margin), >= 0
    # R_diag: [1.0]                # QP cost weight diagonal, one entry > 0 per control; unset = identity
    state_timeout: 0.5             # [s] a state older than this is stale -> fallback (fail-closed)
    nominal_timeout: 0.1           # [s] a nominal received longer ago is stale -> the fallback command, filtered (never the stale nominal)
    # fallback_command: [0.0]      # blind fallback (no grid yet / no gradient); unset = control-bound midpoint
    fallback_mode: safest          # safest = lookahead planner (one-step bang-bang if lookahead_horizon is 0, docs/filter.md); command = fallback_command
    margin: 0.0                    # CBF offset: keep V - margin >= 0
    hold_time: 0.03                # [s] longest time one command stays applied (plant period 0.01 + up to 2 periods of loop latency); > 0 checks each command over that hold on the grid's model (docs/filter.md "Sampled data"); 0 = off
    lookahead_horizon: 0.6         # [s] fallback planner horizon (best bang-bang sequence by min(l, V(T))); 0 = one-step bang-bang
    lookahead_segments: 3          # constant pieces per planned sequence, 1..4 ((2^m + 1)^pieces sequences)
    lookahead_dt: 0.1              # [s] largest integration step of the planner's prediction
    backend: osqp_cached           # QP path: osqp_cached (one warm-started OSQP object per grid) or qpsolvers
    trigger: nominal               # publish on each 'nominal' command, each 'state', or on a 'timer'
    rate: 100.0                    # [Hz] publishing rate when trigger is 'timer'
    value_grid_topic: value_grid   # refined value grid (reliable, transient_local, depth 1)
    state_topic: state             # march_ros/State of the plant
    nominal_topic: nominal_command # march_ros/Control from the (unsafe) nominal controller
    command_topic: safe_command    # filtered march_ros/Control (stamp copied from the state)
    status_topic: filter_status    # march_ros/FilterStatus per command
    state_message: state           # state input: state (march_ros/State on state_topic) or odometry (nav_msgs/Odometry on odom_topic)
    odom_topic: odom               # nav_msgs/Odometry of the robot (state_message odometry)
    state_fields: [position.x, position.y, yaw]  # Odometry field per state axis: position.x|y|z, yaw, pitch, roll, linear.x .. angular.z
    command_message: control       # nominal in / command out: control (march_ros/Control), twist or twist_stamped (geometry_msgs)
    cmd_vel_in_topic: cmd_vel_nominal  # nominal Twist (command_message twist / twist_stamped)
    cmd_vel_out_topic: cmd_vel     # filtered Twist (command_message twist / twist_stamped; other fields 0)
    control_fields: [linear.x, angular.z]  # Twist field per control entry: linear.x .. angular.z
    kernel_slice_topic: ""         # nav_msgs/OccupancyGrid of the kernel slice at the current heading (latched; "" = off)
    kernel_slice_frame: odom       # frame_id of the kernel slice (the frame of the state's x, y)
    kernel_slice_period: 1.0       # [s] between kernel slice messages
    diagnostics_period: 1.0        # [s] between /diagnostics messages (fault counts)
    grid_file: ""                  # optional .npz loaded at configure; a published grid replaces it
    autostart: true                # configure and activate right after start
    executor: single               # command path: single, multi or events (experimental, docs/filter.md); grids arrive through their own receiver process
