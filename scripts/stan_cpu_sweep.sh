#!/usr/bin/env bash
# The one-factor-at-a-time APR sweep (results/stan_cpu/README.md, "What was tried"): Stan_1, cpu
# preset, seed 1, one hyperparameter changed from the paper default per variant.
#   bash scripts/stan_cpu_sweep.sh [OUT=runs/stan_cpu_sweep] [JOBS=2]
# OUT defaults to a folder of its own under runs/: results/stan_cpu_sweep holds the earlier world's
# runs, and a grid re-tables whatever finished runs its folder holds. The reference is built into
# OUT from the bundled synthetic bag unless REF names one.
# Each variant is an ordinary `apr_learning.experiment` grid in OUT/<variant>, so re-running the
# script resumes unfinished runs and skips finished ones. Then
#   python -m apr_learning.eval.sweep_table OUT --baseline <the 3-seed default grid>
# writes OUT/sweep.md / sweep.csv.
set -euo pipefail
OUT="${1:-runs/stan_cpu_sweep}"
JOBS="${2:-2}"
REF="${REF:-$OUT/reference.npz}"
mkdir -p "$OUT"
[ -f "$REF" ] || python -m apr_learning.dataset bags/synthetic_reference -o "$REF"
SONGS_DIR="${SONGS_DIR:-../shared/data/pianomime}"
# "default" re-runs the paper-default APR and PianoMime at seed 1 on this machine: the variants are
# compared with it (the IK prior's closed-loop QP is sensitive to floating-point round-off, so two
# CPUs give different episodes; docs/world.md).
VARIANTS=(
  "default:"
  "w_style_2:apr.w_style=2.0"
  "lambda_0.1:apr.style_lambda=0.1"
  "alpha_0.1:env.residual_scale=0.1"
  "disc_lr_3e-5:apr.disc_learning_rate=3e-5"
  "w_gp_20:apr.w_gp=20"
  "disc_updates_2:apr.disc_updates=2"
)
run_variant() {
  local name="${1%%:*}" setting="${1#*:}"
  local extra=(--methods apr --set "$setting")
  [ -z "$setting" ] && extra=(--methods apr pianomime --jobs 2)
  python -m apr_learning.experiment --song stan --songs-dir "$SONGS_DIR" --seeds 1 "${extra[@]}" \
    --preset cpu --reference "$REF" --out "$OUT/$name" --no-video \
    --note "sweep variant $name (${setting:-paper defaults}); cpu preset, seed 1, synthetic reference"
}
# JOBS variants at a time (each variant is one run).
pids=()
for v in "${VARIANTS[@]}"; do
  run_variant "$v" &
  pids+=($!)
  if [ "${#pids[@]}" -ge "$JOBS" ]; then
    wait "${pids[0]}"
    pids=("${pids[@]:1}")
  fi
done
for p in "${pids[@]}"; do wait "$p"; done
# Then the three changes that weakened D or flattened r_S together (fewer D updates, a slower D, a
# flatter reward), over 3 seeds, against PianoMime over the same 3 seeds, both on this machine.
python -m apr_learning.experiment --song stan --songs-dir "$SONGS_DIR" --seeds 3 --methods pianomime \
  --preset cpu --reference "$REF" --out "$OUT/default" --no-video \
  --note "sweep variant default (paper defaults); cpu preset, seeds 1-3, synthetic reference" &
python -m apr_learning.experiment --song stan --songs-dir "$SONGS_DIR" --seeds 3 --methods apr \
  --set apr.disc_updates=2 --set apr.disc_learning_rate=3e-5 --set apr.style_lambda=0.1 \
  --preset cpu --reference "$REF" --out "$OUT/weak_d_flat_reward" --no-video \
  --note "sweep variant weak_d_flat_reward; cpu preset, seeds 1-3, synthetic reference" &
wait
