# Parameters of the `refiner` lifecycle node (march_ros/nodes/refiner_node.py).
# Use:  python -m march_ros.nodes.refiner_node --ros-args --params-file config/refiner.yaml
#       ros2 launch march_ros refiner.launch.py params_file:=<this file>
# Every value below is the node's default unless noted. Problem parameters
# (config_file ... tol) are re-read at every refinement (configure, ~/refine
# service or action); output_dir and refine_on_startup at configure.
# A bad value makes `configure` fail with a log naming the parameter and the
# fix (the node stays up); `ros2 param set` with a bad value is rejected.
refiner:
  ros__parameters:
    # Problem YAML with system/grid/nominal/solver sections (see config/cruise.yaml,
    # config/quadcopter.yaml). Default: the package's config/cruise.yaml (source tree,
    # else share/march_ros/config/cruise.yaml). Relative paths are relative to the
    # node's working directory, so prefer absolute paths. Unset = that default.
    # config_file: /abs/path/to/config/quadcopter.yaml

    # Override system.name: cruise | quadcopter | 'package.module:Class'.
    # "" keeps the config file's system. A different system drops the file's
    # system params (the new system's defaults are used) and usually needs a
    # config whose grid has that system's number of axes.
    system: ""

    # Override grid.shape: grid nodes per state axis, one entry per axis, each >= 2,
    # at most 20 000 000 nodes in total, e.g. [75, 75] for cruise.
    # Leave unset to keep the config file's grid (an empty list [] has no type in a
    # params file; at runtime an empty integer array also means "config file's grid").
    # grid_shape: [75, 75]

    # Override nominal.type: failure_margin | boxes | grid_file; "" keeps the file's.
    nominal_type: ""

    # Override solver.scheme: first | eno2 | weno3 | weno5; "" keeps the file's.
    scheme: ""

    # Override solver.name: march | global | local; "" keeps the file's.
    solver: ""

    # Override solver.eps, the march's starting band -band_below < V < eps (state-value units,
    # > 0, e.g. 10.5 for cruise). 0.0 keeps the file's value.
    eps: 0.0

    # Override solver.tol: a cell leaks when its numerical Hamiltonian < -tol (>= 0,
    # e.g. 1.0e-3). Negative keeps the file's value.
    tol: -1.0

    # Folder of the result files <problem_hash>.npz (written atomically, with a
    # checksum); also the cache looked up at configure and on every request.
    # "" = $ROS_LOG_DIR/march_ros/grids if ROS_LOG_DIR is set, else ~/.march_ros/grids.
    output_dir: ""

    # At configure, when no valid cached result exists, refine in a worker thread
    # (configure returns at once; the grid is published when done and active).
    refine_on_startup: true

    # Topic of the latched march_ros/msg/ValueGrid (reliable, transient_local,
    # depth 1). Relative names resolve in the node's namespace. Read-only.
    publish_topic: value_grid

    # main() triggers configure + activate itself. false: stay unconfigured and
    # wait for a lifecycle manager (/refiner/change_state). Read-only.
    autostart: true
