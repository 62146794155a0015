#!/usr/bin/env bash
# The test suite on a busy machine: LOAD busy-loop processes (default: one per core) share the CPU with
# it for the whole run, so every test that depends on how much CPU it gets shows up here.
#
#   bash scripts/test_under_load.sh                  # the whole suite beside $(nproc) busy loops
#   LOAD=4 bash scripts/test_under_load.sh -m slow   # other pytest arguments pass through
#
# The busy loops are this script's own children, each bounded by LOAD_MAX_S (default 2 h) through
# `timeout`, and stopped by their pids when the suite ends, fails or is interrupted: nothing else is
# touched. docs/testing.md says what it proves and what it measured.
set -euo pipefail
cd "$(dirname "$0")/.."
LOAD="${LOAD:-$(nproc)}"
LOAD_MAX_S="${LOAD_MAX_S:-7200}"
case "$LOAD" in '' | *[!0-9]*) echo "test_under_load: LOAD must be a whole number, got '$LOAD'" >&2; exit 2 ;; esac
case "$LOAD_MAX_S" in '' | *[!0-9]*) echo "test_under_load: LOAD_MAX_S must be whole seconds" >&2; exit 2 ;; esac

make install >/dev/null
# shellcheck disable=SC1091
source scripts/env.sh

busy=()
stop_load() {
  for pid in "${busy[@]}"; do kill "$pid" 2>/dev/null || true; done
  for pid in "${busy[@]}"; do wait "$pid" 2>/dev/null || true; done
  busy=()
}
trap stop_load EXIT
trap 'stop_load; exit 130' INT TERM
for _ in $(seq 1 "$LOAD"); do
  timeout "$LOAD_MAX_S" sh -c 'while :; do :; done' &
  busy+=("$!")
done
echo "[test_under_load] $LOAD busy loop(s) (pids ${busy[*]:-none}) on $(nproc) core(s), at most ${LOAD_MAX_S} s"
start=$(date +%s)
status=0
python -m pytest -q "$@" || status=$?
read -r load1 load5 load15 _ < /proc/loadavg
echo "[test_under_load] pytest exit $status after $(( $(date +%s) - start )) s; load average $load1 $load5 $load15"
exit "$status"
