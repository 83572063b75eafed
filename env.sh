# shellcheck shell=bash
# Environment of the dh-tracker workspace. Source it (bash or zsh):
#
#     . ./env.sh
#
# It activates .venv (ROS 2 Jazzy from the ros-jazzy-* wheels, made by
# `make venv`), sources install/setup.bash when the workspace is built, and
# sets the ROS defaults below unless they are already set.

if [ -n "${BASH_SOURCE[0]:-}" ]; then
  _dh_root="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
elif [ -n "${ZSH_VERSION:-}" ]; then
  # shellcheck disable=SC2296
  _dh_root="$(cd "$(dirname "${(%):-%x}")" && pwd)"
else
  _dh_root="$(pwd)"
fi
_dh_venv="${DH_VENV:-$_dh_root/.venv}"

# venv's activate and colcon's setup scripts read unset variables: allow
# that while sourcing them, even from a `set -u` script (restored at the end).
case $- in
  *u*) _dh_nounset=1; set +u ;;
  *) _dh_nounset= ;;
esac

if [ ! -x "$_dh_venv/bin/python" ]; then
  echo "env.sh: no virtual environment at $_dh_venv (run 'make venv')" >&2
  unset _dh_root _dh_venv
  if [ -n "$_dh_nounset" ]; then set -u; fi
  unset _dh_nounset
  return 1 2>/dev/null || exit 1
fi

# shellcheck disable=SC1091
. "$_dh_venv/bin/activate"

# Prepend $2 to the colon-separated variable named $1, once.
_dh_prepend() {
  eval "_dh_cur=\"\${$1:-}\""
  case ":$_dh_cur:" in
    *":$2:"*) ;;
    *) eval "export $1=\"$2\${_dh_cur:+:\$_dh_cur}\"" ;;
  esac
  unset _dh_cur
}

# The wheels install a ROS prefix (share/ament_index, lib/, include/) into the
# venv itself. ament's CMake (rosidl_generate_interfaces looks up the
# available type supports in the ament index) and ament_index_python only
# search AMENT_PREFIX_PATH, so the venv has to be on it.
_dh_prepend AMENT_PREFIX_PATH "$_dh_venv"
_dh_prepend CMAKE_PREFIX_PATH "$_dh_venv"

# rclpy dlopen()s the rmw implementation and the type support libraries by
# name from $VENV/lib, and those need the vendored libraries in
# site-packages/ros_*.libs. The wheels' ros_wheels_bootstrapper .pth re-execs
# every venv python with this LD_LIBRARY_PATH anyway; setting it here too
# also covers `python -S`/`-I` and non-Python programs.
for _dh_lib in "$_dh_venv"/lib/python3*/site-packages/ros_*.libs; do
  if [ -d "$_dh_lib" ]; then _dh_prepend LD_LIBRARY_PATH "$_dh_lib"; fi
done
_dh_prepend LD_LIBRARY_PATH "$_dh_venv/lib"

# The workspace's own packages (dh_tracker_msgs, ...), once built.
if [ -f "$_dh_root/install/setup.bash" ] && [ -n "${BASH_VERSION:-}" ]; then
  # shellcheck disable=SC1091
  . "$_dh_root/install/setup.bash"
elif [ -f "$_dh_root/install/setup.zsh" ] && [ -n "${ZSH_VERSION:-}" ]; then
  # shellcheck disable=SC1091
  . "$_dh_root/install/setup.zsh"
elif [ -f "$_dh_root/install/setup.sh" ]; then
  COLCON_CURRENT_PREFIX="$_dh_root/install"
  # shellcheck disable=SC1091
  . "$_dh_root/install/setup.sh"
fi

# ROS defaults: keep DDS traffic on this machine, on a project domain.
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-42}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"

# Loopback only, for real: with LOCALHOST, rmw_fastrtps still advertises the host's own
# address; this Fast DDS profile (shared memory + UDPv4 on 127.0.0.1, discovery by
# initial peers on 127.0.0.1) with SYSTEM_DEFAULT (the rmw keeps the profile's discovery
# settings) advertises loopback locators only. Not applied with your own profile file
# (FASTRTPS_/FASTDDS_DEFAULT_PROFILES_FILE) or another range: ROS_AUTOMATIC_DISCOVERY_RANGE=
# SUBNET before sourcing this file opts out (the nodes and commands apply the same rule,
# dh_tracker_common.dds).
_dh_profile="$_dh_root/src/dh_tracker_common/dh_tracker_common/fastdds_loopback.xml"
case "$RMW_IMPLEMENTATION" in
  rmw_fastrtps*)
    if [ "$ROS_AUTOMATIC_DISCOVERY_RANGE" = LOCALHOST ] && [ -f "$_dh_profile" ] \
        && [ -z "${FASTRTPS_DEFAULT_PROFILES_FILE:-}${FASTDDS_DEFAULT_PROFILES_FILE:-}" ]; then
      export FASTRTPS_DEFAULT_PROFILES_FILE="$_dh_profile"
      export FASTDDS_DEFAULT_PROFILES_FILE="$_dh_profile"
      export ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT
    fi ;;
esac
unset _dh_profile

unset -f _dh_prepend
unset _dh_root _dh_venv _dh_lib
if [ -n "$_dh_nounset" ]; then set -u; fi
unset _dh_nounset
