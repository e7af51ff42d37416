#!/usr/bin/env bash
# Rebuild reports from recorded results, without running anything: summary.md, results.csv,
# results.json and the plots of one run directory; for a multirun sweep directory, those of every
# job plus the sweep's comparison.md / comparison.json. Useful after copying, merging or pruning run
# directories, or after a report format change.
#
#   bash examples/rebuild_report.sh runs/franka-scripted/embodiment=franka,shots=3
#   bash examples/rebuild_report.sh multirun/franka-scripted      # every job of a sweep
#   bash examples/rebuild_report.sh                               # the newest run under runs/
set -euo pipefail
PYTHON=${PYTHON:-python}

dir=${1:-}
if [[ -z $dir ]]; then
  newest=$(ls -t runs/*/results.jsonl runs/*/*/results.jsonl 2>/dev/null | head -n 1 || true)
  if [[ -z $newest ]]; then
    echo "rebuild_report: no run under runs/; pass a directory: bash examples/rebuild_report.sh RUN_DIR" >&2
    exit 2
  fi
  dir=$(dirname "$newest")
fi
dir=${dir%/}

if [[ -f $dir/results.jsonl ]]; then
  exec "$PYTHON" -m roboicl_core report "$dir"
fi

shopt -s nullglob
jobs=("$dir"/*/results.jsonl)
if (( ${#jobs[@]} == 0 )); then
  echo "rebuild_report: $dir holds no results.jsonl, nor does any directory in it; pass a run" \
       "directory (runs/...) or a multirun sweep directory (multirun/...)." >&2
  exit 2
fi
for results in "${jobs[@]}"; do
  "$PYTHON" -m roboicl_core report "$(dirname "$results")"
done
"$PYTHON" - "$dir" <<'PY'
import sys

from roboicl_core.hydra_callbacks import comparison_markdown, write_comparison

print(comparison_markdown(write_comparison(sys.argv[1])), end="")
print(f"wrote {sys.argv[1]}/comparison.md")
PY
