# Parameters of the `refiner` node, generated from its parameter schema by
# scripts/generate_parameter_docs.py: edit the schema, not this file.
# Use: python -m march_ros.nodes.refiner_node --ros-args --params-file config/refiner.yaml
# Or: ros2 launch march_ros refiner.launch.py params_file:=<this file>
# Every value is the node's default. A bad value makes configure fail with a log naming the
# parameter and the fix (the node stays up, unconfigured); a bad `ros2 param set` is refused with
# the reason.
refiner:
  ros__parameters:
    # Problem YAML with system, grid, nominal and solver sections (see docs/problem-files.md).
    # Unset = the package's config/cruise.yaml (source tree, else share/march_ros/config). A
    # relative path is relative to the node's working directory. Applies at the next
    # refinement (configure, service or action).
    # config_file: /abs/path/to/config/quadcopter.yaml    # unset by default

    # Override system.name: cruise, quadcopter, unicycle, ... or 'package.module:Class'; empty
    # = the config file's system. Another system drops the file's system parameters and needs
    # a grid with that system's number of axes. Applies at the next refinement (configure,
    # service or action).
    system: ""

    # Override grid.shape: grid nodes per state axis, one entry per axis; unset or [] = the
    # config file's grid; at most 20,000,000 nodes in all. Allowed: >= 2. Applies at the next
    # refinement (configure, service or action).
    # grid_shape: [75, 75]    # unset by default

    # Override nominal.type: failure_margin, boxes, grid_file, mlp, obstacles, lifted; empty =
    # the config file's. Applies at the next refinement (configure, service or action).
    nominal_type: ""

    # Override solver.scheme: eno2, first, weno3, weno5; empty = the config file's. Applies at
    # the next refinement (configure, service or action).
    scheme: ""

    # Override solver.name: global, local, march; empty = the config file's. Applies at the
    # next refinement (configure, service or action).
    solver: ""

    # Override solver.eps, the inner width of the march's starting band -band_below < V < eps
    # (a performance setting, e.g. 10.5 for cruise); 0 = the config file's. Unit: value units.
    # Allowed: >= 0. Applies at the next refinement (configure, service or action).
    eps: 0.0

    # Override solver.tol: a cell leaks when its numerical Hamiltonian is below -tol (e.g.
    # 1.0e-3); negative = the config file's. Applies at the next refinement (configure,
    # service or action).
    tol: -1.0

    # Folder of the result files <problem_hash>.npz (written atomically with a checksum), also
    # the cache looked up at configure and on every request; empty =
    # $ROS_LOG_DIR/march_ros/grids if ROS_LOG_DIR is set, else ~/.march_ros/grids. Applies at
    # configure.
    output_dir: ""

    # At configure, when no valid cached result exists, refine in a worker thread (configure
    # returns at once; the grid is published when it is certified and the node is active).
    # Applies at configure.
    refine_on_startup: true

    # Topic of the latched march_ros/msg/ValueGrid (reliable, transient_local, depth 1); a
    # relative name resolves in the node's namespace. Allowed: not empty. Applies at start.
    # Read-only.
    publish_topic: value_grid

    # main() configures and activates the node itself; false = stay unconfigured and wait for
    # a lifecycle manager (/refiner/change_state). Applies at start. Read-only.
    autostart: true
