#!/usr/bin/env bash
# The README's results table (issue 19): Stan_1 and rousseau_twinkle, APR vs PianoMime, 3 seeds, on
# one machine, the defaults (PianoMime's forearm slides, the least_strain thumb split), the bundled
# synthetic reference. Then which Φ dimensions still separate (eval.separation, with the reference
# report's out-of-reach flags).
#   bash scripts/table_two_songs.sh [OUT=results/table_two_songs] [PRESET=demo] [SEEDS=3] [JOBS=2]
# An ordinary `apr_learning.experiment` grid: re-running the script resumes unfinished runs and
# skips finished ones (~60 min for the demo preset on 2 cores, two runs at a time).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
OUT="${1:-results/table_two_songs}"
PRESET="${2:-demo}"
SEEDS="${3:-3}"
JOBS="${4:-2}"
SONGS_DIR="${APR_SONGS_DIR:-../shared/data/pianomime}"
REPORTS="${REPORTS:-results/reference_report}"  # SONG/reference_report.json: the out-of-reach flags
mkdir -p "$OUT"
[ -f "$OUT/reference.npz" ] || python -m apr_learning.dataset bags/synthetic_reference \
  -o "$OUT/reference.npz" --plot "$OUT/reference.png"
python -m apr_learning.experiment --song stan --song rousseau_twinkle --songs-dir "$SONGS_DIR" \
  --methods apr pianomime --seeds "$SEEDS" --preset "$PRESET" --reference "$OUT/reference.npz" \
  --out "$OUT" --jobs "$JOBS" --no-video \
  --note "preset $PRESET, seeds 1-$SEEDS, $JOBS runs at a time on one machine; issue 19's defaults (PianoMime forearm slides, least_strain thumb split); synthetic reference"
for song in stan rousseau_twinkle; do
  [ -f "$REPORTS/$song/reference_report.json" ] || python -m apr_learning.eval.reference_report \
    "$OUT/reference.npz" --song "$song" --songs-dir "$SONGS_DIR" --out "$REPORTS/$song"
done
python -m apr_learning.eval.separation "$OUT" --reference "$OUT/reference.npz" \
  --report "stan=$REPORTS/stan/reference_report.json" \
  --report "rousseau_twinkle=$REPORTS/rousseau_twinkle/reference_report.json"
