# A value function (refined control barrier function) sampled on a regular grid,
# together with everything needed to re-use it safely: the system it belongs to,
# the grid geometry, the control bounds it was computed for and solver stats.
# Published latched (reliable, transient_local, depth 1).

# header.stamp: time the grid was produced; header.frame_id: state frame (may be empty).
std_msgs/Header header

# Name of the dynamics model, e.g. "cruise" (key into march_ros.systems).
string system
# All dynamics parameters of that model as a JSON object (SI units), so a
# consumer can rebuild exactly the same dynamics.
string system_params_json

# One entry per state dimension (all arrays below of length n = len(shape)).
# Human-readable axis names, e.g. ["v", "h"].
string[] axis_names
# Units of each axis, e.g. ["m/s", "m"]; "rad" for angles.
string[] axis_units
# Lower bound of each axis (grid coordinate of the first node), in axis units.
float64[] lo
# Upper bound of each axis, in axis units. For a non-periodic axis the last node
# lies at hi; for a periodic axis hi is identified with lo and is NOT a node
# (spacing = (hi - lo) / shape[i]); otherwise spacing = (hi - lo) / (shape[i] - 1).
float64[] hi
# Number of grid nodes along each axis.
uint32[] shape
# True if the axis wraps around (e.g. an angle on [-pi, pi)).
bool[] periodic

# Memory layout of `values`: "C" = row-major, last axis varies fastest.
string data_order
# The value function at the nodes, prod(shape) entries in `data_order`.
# Convention: value >= 0 means inside the safe set / viability kernel.
float64[] values

# Box bounds of the control input used during refinement (length m each), in
# the control's units.
float64[] control_lo
float64[] control_hi
# Box bounds of the disturbance the result was refined for (one entry per
# disturbance input each); both empty: the system's own bounds. A consumer
# rebuilds the system with this box, and the filter refuses a grid whose box does
# not contain its own system's.
float64[] disturbance_lo
float64[] disturbance_hi

# Number of grid nodes with value >= 0 (size of the computed viability kernel).
uint64 kernel_cells
# True if the result passed the certificate check (the zero super-level set is
# control invariant on the grid).
bool certified
# Number of nodes that failed the certificate check (0 if certified).
uint64 certificate_leaky_cells
# How a consumer recomputes the certificate from the values: a JSON object
# {scheme, eps, below, tol, dissipation, boundary, outside_cells}
# (march_ros.certificate.certificate_settings). The filter does, before it uses a grid.
string certificate_json

# Hash identifying the problem (system, parameters, grid, controls, solver
# settings); used as the cache key.
string problem_hash
# Solver that produced the grid ("march", "global" or "local") and its numerical scheme.
string solver
string scheme
# Number of solver iterations (sweeps / time steps) performed.
uint32 iterations
# Number of Hamiltonian evaluations (per-node) performed.
uint64 hamiltonians
# Wall-clock time of the computation, in seconds.
float64 wall_time
# Why the solver stopped, e.g. "converged", "max_iterations", "canceled".
string stop_reason
