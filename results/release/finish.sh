#!/usr/bin/env bash
# When every part of the release has finished: its outputs replace the older results in results/,
# and the reports are regenerated from its runs by this checkout's report code.
#   results/release/finish.sh          (from anywhere in the checkout; $RELEASE_OUT as for run.sh)
# It refuses, changing nothing, while a part is missing or unfinished, or a run names another commit.
set -euo pipefail
COMMIT=d48d335ca6772c54cff8b1cacd026de0585ecf2b
OUT=${RELEASE_OUT:-/work/release_out}
cd "$(git rev-parse --show-toplevel)"
runs=(reproduction figure3_seeds_10-29 fleet fleet_newcomer_similar fleet_newcomer_dissimilar)
python - "$OUT" "$COMMIT" "${runs[@]}" <<'EOF'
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
git rm -rq results/reproduction results/fleet results/pilot results/warm_start
for part in "${runs[@]}" warm_start; do
  rm -rf "results/$part"
  cp -r "$OUT/$part" "results/$part"
done
find results \( -name "*.lock" -o -name "*.partial" \) -delete  # locks, and no unfinished pre-training
git rm -rq results/release/reproduction  # the staging copy of the unfinished reproduction
cp "$OUT"/*.log results/release/
fleet-rl reproduce --report --out results/figure3_seeds_10-29
fleet-rl reproduce --report --out results/reproduction --more-seeds results/figure3_seeds_10-29
fleet-rl fleet --report --out results/fleet --bench-csv results/fleet/bench.csv
for part in fleet_newcomer_similar fleet_newcomer_dissimilar; do
  fleet-rl fleet --report --out "results/$part"
done
git add -A results
echo "results/ now holds the release: write results/warm_start/README.md, and rewrite the README's Results and docs/reproduction.md from the reports"
