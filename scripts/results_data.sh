#!/usr/bin/env bash
# Restore the bulky data behind the committed results (the evaluation episodes' rollouts, *.npz
# under */rollouts/, the runs' TensorBoard event files, and the superseded stan_cpu record's posture
# video) into the results/ tree, where .gitignore
# keeps them out of commits. They were committed until ARCHIVE_COMMIT and left the tree so that a
# checkout fits one 64 MiB transfer to a GPU machine (issue 29); git history still holds them.
# Needed only to re-run the summaries from the data (apr_learning.eval.separation, sweep_table,
# the learning curves); the tables, plots, separation.md files and videos are committed as they are.
#
#   bash scripts/results_data.sh            # restore all 122 files (26 MB of rollouts, 4 MB of events, 2.5 MB of video)
#   bash scripts/results_data.sh --list     # list them only
set -euo pipefail
cd "$(dirname "$0")/.."
ARCHIVE_COMMIT=0b81b81a03fdac8954e7d31546af6cbbc3e2e7f5
if ! git cat-file -e "$ARCHIVE_COMMIT^{commit}" 2>/dev/null; then
  echo "error: commit $ARCHIVE_COMMIT is not in this clone (a shallow clone?): run" \
       "'git fetch --unshallow' (or clone without --depth) and try again" >&2
  exit 2
fi
mapfile -t files < <(git ls-tree -r --name-only "$ARCHIVE_COMMIT" -- results |
                     grep -E '/rollouts/[^/]*\.npz$|events\.out\.tfevents\.|^results/stan_cpu/stan/posture_side_by_side\.mp4$')
if [ "${1:-}" = "--list" ]; then
  printf '%s\n' "${files[@]}"
  exit 0
fi
git archive "$ARCHIVE_COMMIT" -- "${files[@]}" | tar -x
echo "restored ${#files[@]} files under results/ from $ARCHIVE_COMMIT (ignored by git)"
