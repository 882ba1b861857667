#!/usr/bin/env bash
# Every experiment (and every fleet strategy) at a tiny budget, its rows without the timing columns
# written to OUT/<run>.csv: run it before and after a refactor and compare the two directories
# (cmp each file; identical files mean identical results for these seeds and settings).
#   scripts/tiny_runs.sh OUT
set -euo pipefail
if [ $# -ne 1 ]; then echo "usage: scripts/tiny_runs.sh OUT (an empty or new directory)" >&2; exit 2; fi
if [ -e "$1" ] && [ ! -d "$1" ]; then echo "tiny_runs.sh: $1 is a file; give an empty OUT directory" >&2; exit 2; fi
OUT=$(realpath -m "$1"); cd "$(dirname "$0")/.."
if [ -e "$OUT/runs" ]; then echo "tiny_runs.sh: $OUT/runs exists; give an empty OUT" >&2; exit 2; fi
mkdir -p "$OUT"; failed=0
TINY="episodes=2 horizon=6 optim.iterations=3 model.fit_iterations=5 threads=1 progress=false pretrain.episodes=1 pretrain.iterations=2 optim.restarts=1"
run() { name=$1; shift; python scripts/run.py "$@" $TINY hydra.run.dir="$OUT/runs/$name" cache_dir="$OUT/cache" > /dev/null 2>&1 || { echo "$name failed" >&2; failed=1; }; }
for e in upper_bound naive dependent_gp target_only all_agents most_similar; do run $e +experiment=$e; done
run correlation_sweep +experiment=correlation_sweep 'mass_grid=[1.0,2.0]'
run minimize +experiment=target_only env=pendulum trials=2 optim.method=minimize
for s in independent pooled dependent top_k guarded guarded_returns; do run fleet_$s +experiment=fleet fleet.size=3 strategy=$s; done
for d in "$OUT"/runs/*/; do
  python -c "import pandas as pd, sys; pd.read_csv(sys.argv[1]).drop(columns=['fit_seconds', 'policy_seconds']).to_csv(sys.argv[2], index=False)" "$d/episodes.csv" "$OUT/$(basename "$d").csv"
done
ls "$OUT"/*.csv | wc -l
exit $failed
