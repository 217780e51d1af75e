# Status of the CBF-QP safety filter, published once per filtered command.

# header.stamp: time the filter step ran.
std_msgs/Header header
# True if the safe control differs from the nominal one (the CBF constraint was active).
bool intervened
# True if the QP could not be used and a fallback control was sent instead.
bool fallback
# Machine-readable reason for the outcome: "inactive" (nominal was safe, passed
# unchanged), "ok" (QP changed it), or a fail-closed fault, for which the
# fallback was published: "no_grid", "bad_input", "stale_state", "stale_nominal",
# "state_outside_grid", "qp_infeasible", "qp_failed".
string reason
# CBF value h(x) at the current state (>= 0 means safe), from the value grid.
float64 value
# Slack of the CBF constraint at u_safe: dh/dx (f + g u) + alpha(h) (>= 0 satisfied).
float64 constraint_slack
# How the control was found: the QP solver's status (e.g. "solved", "infeasible"),
# "exact (OSQP: <its status>)" when OSQP's answer did not verify and the exact minimiser
# was used, or "hold_check" when the sampled-data check moved the control.
string qp_status
# Time spent in the filter step, in seconds.
float64 compute_time
# Nominal (requested) control input.
float64[] u_nominal
# Control input actually sent after filtering; empty when nothing was sent (an unchecked blind
# fallback - no grid or no usable state - with no fallback_command configured).
float64[] u_safe
# Running totals since the filter started: number of interventions and fallbacks.
uint64 interventions
uint64 fallbacks
# Running fault counters: fault_counts[i] is how often fault_names[i] occurred.
string[] fault_names
uint64[] fault_counts
# problem_hash of the ValueGrid in use ("" if none).
string problem_hash
# Age of the state used, in seconds (now - state.header.stamp).
float64 state_age
