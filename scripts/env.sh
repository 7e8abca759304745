# Source this file (bash or zsh) to work with the project's set-up:
#   source scripts/env.sh
# - activates <repo>/.venv (created by scripts/setup),
# - puts the venv prefix on AMENT_PREFIX_PATH (ament index, share/<pkg>, lib/<pkg>/<executable>),
# - keeps DDS discovery on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST), or, with
#   ACTUATION_DDS_ADDRESS and ACTUATION_DDS_PEERS set, on those addresses only (network mode),
# - sets ROS_DOMAIN_ID only if it is not set yet: derived from the checkout path, so every shell of
#   this checkout talks on the same domain and other checkouts (e.g. CI clones) use another one.
if [ -n "${BASH_VERSION:-}" ]; then
  _actsim_src="${BASH_SOURCE[0]}"
elif [ -n "${ZSH_VERSION:-}" ]; then
  eval '_actsim_src="${(%):-%x}"'
else
  _actsim_src="${0}"
fi
_actsim_root="$(cd "$(dirname "$_actsim_src")/.." && pwd -P)"
if [ ! -x "$_actsim_root/.venv/bin/python" ]; then
  echo "env.sh: $_actsim_root/.venv does not exist: run $_actsim_root/scripts/setup first" >&2
  unset _actsim_src _actsim_root
  return 1 2>/dev/null || exit 1
fi
# a guard exported by another venv's ros_wheels_bootstrapper would stop ours from setting LD_LIBRARY_PATH
unset _ROS_WHEELS_BOOTSTRAP_COMPLETE
. "$_actsim_root/.venv/bin/activate"
case ":${AMENT_PREFIX_PATH:-}:" in
  *":$_actsim_root/.venv:"*) ;;
  *) export AMENT_PREFIX_PATH="$_actsim_root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
esac
if [ -n "${ACTUATION_DDS_ADDRESS:-}" ]; then
  # network mode (actuation_core/actuation_core/dds.py): this host's address only, unicast discovery of
  # ACTUATION_DDS_PEERS, no multicast
  if ! _actsim_profile="$("$_actsim_root/.venv/bin/python" -m actuation_core.dds)"; then
    unset _actsim_src _actsim_root _actsim_profile
    return 1 2>/dev/null || exit 1
  fi
  export ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT
  export FASTRTPS_DEFAULT_PROFILES_FILE="$_actsim_profile"
  unset ROS_STATIC_PEERS _actsim_profile
else
  export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
  # Fast DDS on UDPv4 127.0.0.1 only, without shared memory (actuation_core/config/fastdds_loopback.xml)
  export FASTRTPS_DEFAULT_PROFILES_FILE="${FASTRTPS_DEFAULT_PROFILES_FILE:-$_actsim_root/actuation_core/config/fastdds_loopback.xml}"
fi
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
  ROS_DOMAIN_ID=$(( $(printf '%s' "$_actsim_root" | cksum | cut -d' ' -f1) % 100 + 1 ))
  export ROS_DOMAIN_ID
fi
unset _actsim_src _actsim_root
