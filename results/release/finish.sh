#!/usr/bin/env bash
# When every part of the release has finished: its outputs replace the older results in results/,
# and the reports are regenerated from its runs by this checkout's report code.
#   results/release/finish.sh          (from anywhere in the checkout; $RELEASE_OUT as for run.sh)
# It refuses, changing nothing, while a part is missing or unfinished, or a run names another commit.
# The reports come from this checkout's venv ($FLEET_RL, default .venv/bin/fleet-rl), not the pinned one.
# If a step fails after results/ has begun to change, results/ is restored to its committed state.
set -euo pipefail
COMMIT=d48d335ca6772c54cff8b1cacd026de0585ecf2b
OUT=${RELEASE_OUT:-/work/release_out}
cd "$(git rev-parse --show-toplevel)"
FLEET_RL=${FLEET_RL:-$PWD/.venv/bin/fleet-rl}
[ -x "$FLEET_RL" ] || { echo "finish.sh: no fleet-rl at $FLEET_RL (install this checkout, or set FLEET_RL)" >&2; exit 2; }
[ -z "$(git status --porcelain -- results)" ] || { echo "finish.sh: results/ has uncommitted changes; commit or remove them first" >&2; exit 2; }
runs=(reproduction figure3_seeds_10-29 fleet fleet_newcomer_similar fleet_newcomer_dissimilar)
"$(dirname "$FLEET_RL")/python" - "$OUT" "$COMMIT" "${runs[@]}" <<'EOF'
import json, sys
from pathlib import Path
out, commit, parts = Path(sys.argv[1]), sys.argv[2], sys.argv[3:]
figure3 = ["all_agents", "most_similar", "target_only"]
newcomer = ["dependent", "guarded_returns", "independent", "top_k"]
expected = {
    "reproduction": ["correlation_sweep/seeds_0-4", "correlation_sweep/seeds_5-9", "dependent_gp", "naive",
                     "upper_bound", *figure3],
    "figure3_seeds_10-29": figure3,
    "fleet": ["dependent", "guarded", "guarded_returns", "independent", "pooled", "top_k"],
    "fleet_newcomer_similar": newcomer,
    "fleet_newcomer_dissimilar": newcomer,
}
bad = []
for part in parts:
    found = sorted((out / part / "runs").rglob("status.json"))
    names = sorted(str(s.parent.relative_to(out / part / "runs")) for s in found)
    if names != sorted(expected[part]):
        bad.append(f"{part}: runs {names}, expected {sorted(expected[part])}")
    for s in found:
        status = json.loads(s.read_text())
        if not status.get("finished"):
            bad.append(f"{s.parent.relative_to(out)}: not finished")
        if status.get("code_versions") != [commit]:
            bad.append(f"{s.parent.relative_to(out)}: code {status.get('code_versions')}")
for name in ("heldout_all_agents.csv", "heldout_most_similar.csv", "profile_all_agents_warm.txt",
             "profile_all_agents_cold.txt", "profile_most_similar_warm.txt", "profile_most_similar_cold.txt"):
    if not (out / "warm_start" / name).is_file():
        bad.append(f"warm_start/{name}: missing")
if not (out / "fleet" / "bench.csv").is_file():
    bad.append("fleet/bench.csv: missing (run.sh fleet_bench)")
if bad:
    sys.exit("finish.sh: the release is not complete: " + "; ".join(bad))
EOF
restore() {
  echo "finish.sh: failed; results/ restored to its committed state" >&2
  git reset -q -- results && git checkout -- results && git clean -fdq -- results
}
trap restore ERR
git rm -rq results/reproduction results/fleet results/pilot results/warm_start
for part in "${runs[@]}" warm_start; do
  rm -rf "results/$part"
  cp -r "$OUT/$part" "results/$part"
done
find results \( -name "*.lock" -o -name "*.partial" \) -delete  # locks, and no unfinished pre-training
for part in "${runs[@]}" warm_start; do  # the staging copies of the unfinished parts
  git rm -rq --ignore-unmatch "results/release/$part"
  rm -rf "results/release/$part"
done
cp "$OUT"/*.log results/release/
newcomer=(--strategy independent --strategy dependent --strategy top_k --strategy guarded_returns)
"$FLEET_RL" reproduce --report --out results/figure3_seeds_10-29
"$FLEET_RL" reproduce --report --out results/reproduction --more-seeds results/figure3_seeds_10-29
"$FLEET_RL" fleet --report --out results/fleet --bench-csv results/fleet/bench.csv
for part in fleet_newcomer_similar fleet_newcomer_dissimilar; do
  "$FLEET_RL" fleet --report --out "results/$part" "${newcomer[@]}"
done
git add -A results
trap - ERR
echo "results/ now holds the release. Rewrite from the reports: the README's Results, docs/reproduction.md"
echo "(results/release/docs_reproduction_draft.md and the Figure 3 section), and the pages that name the removed"
echo "results: docs/pilot.md (results/pilot), docs/history.md and docs/benchmarks.md (results/warm_start, results/release)"
