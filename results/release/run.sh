#!/usr/bin/env bash
# Run (or continue) one part of the release from the worktree pinned at its commit.
#   results/release/run.sh PART      PART: reproduction | figure3_seeds_10-29 | fleet_bench | fleet |
#                                          fleet_newcomer_similar | fleet_newcomer_dissimilar | warm_start
# Every part resumes from its last finished episode when run again. Outputs go to $RELEASE_OUT
# (default /work/release_out), logs of each invocation to $RELEASE_OUT/PART_N.log.
# While a part runs, change this file only by replacing it (write a copy, then mv): bash reads a
# running script from its file as it goes.
# RELEASE_JOBS (default 2): how many runs of figure3_seeds_10-29 (its experiments) or of a fleet part (its
# strategies) go at once; 1 while another part holds a core (the runs do not depend on it).
set -euo pipefail
COMMIT=d48d335ca6772c54cff8b1cacd026de0585ecf2b
TREE=${RELEASE_TREE:-/work/release}
OUT=${RELEASE_OUT:-/work/release_out}
part=${1:?"usage: $0 PART"}
if [ ! -d "$TREE" ]; then
  git worktree add --detach "$TREE" "$COMMIT"
fi
[ "$(git -C "$TREE" rev-parse HEAD)" = "$COMMIT" ] || { echo "$TREE is not at $COMMIT" >&2; exit 2; }
if [ ! -x "$TREE/.venv/bin/fleet-rl" ]; then
  python3 -m venv "$TREE/.venv"
  "$TREE/.venv/bin/pip" install -q torch==2.13.0
  "$TREE/.venv/bin/pip" install -q -e "$TREE"
fi
jobs=${RELEASE_JOBS:-2}
# the newcomer scenarios: options first, then every override (argparse takes the overrides in one group)
scenario=(--trials 10 --jobs "$jobs" --strategy independent --strategy dependent --strategy top_k --strategy guarded_returns)
newcomers=(env=cartpole fleet.arrival=newcomers fleet.newcomers=1 fleet.experience=5)
case "$part" in
  reproduction) cmd=(reproduce --out "$OUT/reproduction") ;;
  figure3_seeds_10-29)
    cmd=(reproduce --figure "Figure 3" --trials 20 --jobs "$jobs" --out "$OUT/figure3_seeds_10-29" seed=10) ;;
  fleet_bench)  # the fleet's cost and memory against N, for fleet_claims.md's scale claims (alone on the machine)
    mkdir -p "$OUT/fleet"
    cd "$TREE"
    "$TREE/.venv/bin/python" scripts/bench.py fleet --sizes 2 4 8 16 32 --csv "$OUT/fleet/bench.csv" | tee "$OUT/fleet/bench.txt"
    exit 0 ;;
  warm_start)  # warm refits against cold fits on the finished reproduction's Figure 3 runs (seed 0)
    mkdir -p "$OUT/warm_start"
    cd "$TREE"
    bench=("$TREE/.venv/bin/python" scripts/bench.py)
    for name in all_agents most_similar; do
      runs=(--run-dir "$OUT/reproduction/runs/$name" --cache "$OUT/reproduction/cache")
      "${bench[@]}" heldout "${runs[@]}" --episodes 3 6 --seeds 0 --csv "$OUT/warm_start/heldout_$name.csv" \
        "+experiment=$name" | tee "$OUT/warm_start/heldout_$name.txt"
      "${bench[@]}" profile "${runs[@]}" --episode 6 "+experiment=$name" | tee "$OUT/warm_start/profile_${name}_warm.txt"
      "${bench[@]}" profile "${runs[@]}" --episode 6 "+experiment=$name" model.refit_iterations=null \
        | tee "$OUT/warm_start/profile_${name}_cold.txt"
    done
    exit 0 ;;
  fleet) cmd=(fleet --trials 10 --jobs "$jobs" --out "$OUT/fleet" --bench-csv "$OUT/fleet/bench.csv") ;;
  fleet_newcomer_similar) cmd=(fleet "${scenario[@]}" --out "$OUT/$part" "${newcomers[@]}" fleet.size=5 'fleet.spread=[0.5,0.7]') ;;
  fleet_newcomer_dissimilar) cmd=(fleet "${scenario[@]}" --out "$OUT/$part" "${newcomers[@]}" fleet.size=4) ;;
  *) echo "unknown part $part" >&2; exit 2 ;;
esac
mkdir -p "$OUT"
n=1
while [ -e "$OUT/${part}_$n.log" ]; do n=$((n + 1)); done
cd "$TREE"
echo "$(date -u '+%F %T') start: fleet-rl ${cmd[*]}" | tee "$OUT/${part}_$n.log"
rc=0
"$TREE/.venv/bin/fleet-rl" "${cmd[@]}" >> "$OUT/${part}_$n.log" 2>&1 || rc=$?
echo "$(date -u '+%F %T') end (exit status $rc)" >> "$OUT/${part}_$n.log"
exit "$rc"
