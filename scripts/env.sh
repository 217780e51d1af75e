# Source this before running a march_ros node by hand:   source scripts/env.sh
#
# The nodes take the ROS environment they are given and never change it; this
# script gives the shell the project's venv and a loopback-only ROS 2
# environment: discovery on localhost only (ROS_LOCALHOST_ONLY is ignored by
# Kilted), the loopback Fast DDS profile, a ROS_DOMAIN_ID that is the same in
# every shell of this user (so nodes started in two shells find each other;
# set ROS_DOMAIN_ID first to choose another) and logs under build/ros_log.
_march_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)"
if [[ ! -x "$_march_root/.venv/bin/python" ]]; then
  echo "scripts/env.sh: no .venv yet; run 'make setup' (or 'bash scripts/setup.sh') first" >&2
  return 1 2>/dev/null || exit 1
fi
# shellcheck disable=SC1091
source "$_march_root/.venv/bin/activate"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
unset ROS_STATIC_PEERS
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( $(id -u) % 100 + 1 ))}"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$_march_root/build/ros_log}"
export FASTDDS_DEFAULT_PROFILES_FILE="$_march_root/config/fastdds_localhost.xml"
mkdir -p "$ROS_LOG_DIR"
echo "march_ros env: ROS_DOMAIN_ID=$ROS_DOMAIN_ID ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_LOG_DIR=$ROS_LOG_DIR"
unset _march_root
