# Source me: the environment every APR Pianist process runs in (venv or stock ROS 2 Jazzy).
#   source scripts/env.sh
# Sets AMENT_PREFIX_PATH, keeps DDS on loopback, loads the Fast DDS profile, and reserves a
# ROS_DOMAIN_ID no other live APR session on this machine holds (unless you set one yourself).
_apr_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)"
_apr_venv="${APR_VENV:-$_apr_root/.venv}"
if [ -d "$_apr_venv" ] && [ -z "${VIRTUAL_ENV:-}" ]; then
  export VIRTUAL_ENV="$_apr_venv"
  export PATH="$_apr_venv/bin:$PATH"
fi
# The ROS wheels never set this; package lookups (ament_index) need it.
case ":${AMENT_PREFIX_PATH:-}:" in
  *":$_apr_venv:"*) ;;
  *) export AMENT_PREFIX_PATH="$_apr_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
esac
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export FASTRTPS_DEFAULT_PROFILES_FILE="$_apr_root/config/fastdds.xml"
export FASTDDS_DEFAULT_PROFILES_FILE="$_apr_root/config/fastdds.xml"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
  # Reserve a domain: a directory per domain holding the owner's PID; stale ones are reclaimed.
  _apr_locks="${TMPDIR:-/tmp}/apr-ros-domains"
  mkdir -p "$_apr_locks"
  for _apr_d in $(seq 1 101 | shuf); do
    if mkdir "$_apr_locks/$_apr_d" 2>/dev/null; then
      echo $$ >"$_apr_locks/$_apr_d/pid"; export ROS_DOMAIN_ID=$_apr_d; break
    fi
    _apr_pid="$(cat "$_apr_locks/$_apr_d/pid" 2>/dev/null || echo 0)"
    if ! kill -0 "$_apr_pid" 2>/dev/null; then
      echo $$ >"$_apr_locks/$_apr_d/pid"; export ROS_DOMAIN_ID=$_apr_d; break
    fi
  done
fi
unset _apr_root _apr_venv _apr_locks _apr_d _apr_pid
