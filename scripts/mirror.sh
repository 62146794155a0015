#!/usr/bin/env bash
# The live mirror graph from the venv, one command: what `ros2 launch apr_bringup mirror.launch.py`
# starts. quest_bridge, hand_markers and hand_retargeter run in the background, hand_mirror in the
# foreground; Ctrl-C (or the mirror's end) stops all four (docs/mirror.md).
#   scripts/mirror.sh [hand_mirror options]          e.g. scripts/mirror.sh --viewer --scale 1.2
#   BRIDGE_ARGS="--bind-address 0.0.0.0 --https true" scripts/mirror.sh      (the Wi-Fi route)
#   NAMESPACE=/studio2 scripts/mirror.sh                                     (all four nodes there)
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
# shellcheck source=env.sh
source "$here/env.sh"
ns=()
if [ -n "${NAMESPACE:-}" ]; then ns=(--namespace "$NAMESPACE"); fi
pids=()
stop() {
  for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null; done
  wait "${pids[@]}" 2>/dev/null
}
trap stop EXIT
# shellcheck disable=SC2086  # BRIDGE_ARGS is a list of flags
quest_bridge "${ns[@]}" ${BRIDGE_ARGS:-} &
pids+=($!)
hand_markers "${ns[@]}" &
pids+=($!)
hand_retargeter "${ns[@]}" &
pids+=($!)
hand_mirror "${ns[@]}" "$@"
