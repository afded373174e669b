# Source this file (bash or zsh) to run the suite's nodes by hand:  source tools/env.sh
# It activates .venv, sources the colcon workspace and applies the suite's DDS settings.
_fes_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)"
export VIRTUAL_ENV="$_fes_root/.venv"
export PATH="$_fes_root/.venv/bin:$PATH"
export AMENT_PREFIX_PATH="$_fes_root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
# shellcheck disable=SC1091
. "$_fes_root/install/setup.sh"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export FASTRTPS_DEFAULT_PROFILES_FILE="${FASTRTPS_DEFAULT_PROFILES_FILE:-$_fes_root/config/dds/fastdds_profile.xml}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
# Check message field types and fixed array lengths on assignment (rosidl_generator_py).
export ROS_PYTHON_CHECK_FIELDS="${ROS_PYTHON_CHECK_FIELDS:-1}"
unset _fes_root
