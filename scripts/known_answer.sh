#!/usr/bin/env bash
# Checks that the APR machinery works when the answer is known (issue 19), on one machine:
#   prior:  reference = Φ of the IK prior's own rollout        -> D near 0.5, APR ends where PianoMime ends
#   offset: reference = the prior under a fixed, reachable residual offset (MCP flexed, PIP/DIP
#           extended on all four long fingers, both hands)     -> policy Φ moves toward it, D falls
# Resumable: re-run the same command. Usage: bash scripts/known_answer.sh [OUT] [SEEDS] [PRESET]
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
OUT="${1:-results/known_answer}"
SEEDS="${2:-3}"
PRESET="${3:-demo}"
SONGS="${APR_SONGS_DIR:-../shared/data/pianomime}"
OFFSET=(--offset A_FFJ3=1 --offset A_MFJ3=1 --offset A_RFJ3=1 --offset A_LFJ3=1
        --offset A_FFJ0=-1 --offset A_MFJ0=-1 --offset A_RFJ0=-1 --offset A_LFJ0=-1)
mkdir -p "$OUT"
[ -f "$OUT/reference_prior.npz" ] || python -m apr_learning.dataset.rollout_reference --song stan \
  --songs-dir "$SONGS" -o "$OUT/reference_prior.npz"
[ -f "$OUT/reference_offset.npz" ] || python -m apr_learning.dataset.rollout_reference --song stan \
  --songs-dir "$SONGS" -o "$OUT/reference_offset.npz" "${OFFSET[@]}"
python -m apr_learning.experiment --song stan --songs-dir "$SONGS" --methods apr pianomime \
  --seeds "$SEEDS" --preset "$PRESET" --reference "$OUT/reference_prior.npz" --out "$OUT/prior" --no-video
python -m apr_learning.experiment --song stan --songs-dir "$SONGS" --methods apr \
  --seeds "$SEEDS" --preset "$PRESET" --reference "$OUT/reference_offset.npz" --out "$OUT/offset" --no-video
python -m apr_learning.eval.known_answer "$OUT"
