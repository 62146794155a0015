#!/usr/bin/env bash
# bench/env_speed.py --no-vec on the session's base commit and on this tree, alternating ROUNDS
# times (the host's speed drifts between runs; alternating keeps it from favouring either side).
#   BASE=/path/to/worktree-of-fc95c73 ROUNDS=3 bash results/env_speed/issue29_session2/alternate.sh
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../../.." && pwd)"
base="${BASE:?set BASE to a worktree of the base commit}"
rounds="${ROUNDS:-3}"
songs="$root/../shared/data/pianomime"
run() {  # $1 label, $2 checkout
  local src="$2/src"
  PYTHONPATH="$src/apr_hand:$src/apr_sim:$src/apr_learning:${PYTHONPATH:-}" \
    python "$2/bench/env_speed.py" --no-vec --steps 300 --songs-dir "$songs" > "$here/speed_$1.txt" 2>&1
  echo "== $1"; tail -5 "$here/speed_$1.txt"
}
for r in $(seq 1 "$rounds"); do
  run "base$r" "$base"
  run "new$r" "$root"
done
