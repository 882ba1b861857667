#!/usr/bin/env bash
# Keep a part's state in git: copy $RELEASE_OUT/PART (its runs, finished or not, their checkpoints,
# the pre-training cache and the logs) over results/release/PART, without lock files, so that the
# part can continue from this repository if $RELEASE_OUT is lost. Run it while the part is stopped.
#   results/release/snapshot.sh PART
# The reports in results/release/PART (claims.md, tables, figures) are kept; regenerate them after.
set -euo pipefail
OUT=${RELEASE_OUT:-/work/release_out}
part=${1:?"usage: $0 PART"}
src=$OUT/$part
dst=$(cd "$(dirname "$0")" && pwd)/$part
[ -d "$src" ] || { echo "no outputs of part $part at $src" >&2; exit 2; }
if pgrep -f "fleet-rl .*--out $src( |$)" > /dev/null; then
  echo "part $part is running; stop it before taking its snapshot" >&2
  exit 2
fi
mkdir -p "$dst"
for item in "$src"/*; do
  rm -rf "${dst:?}/$(basename "$item")"
  cp -r "$item" "$dst/"
done
find "$dst" -name '*.lock' -delete
echo "$part: $(find "$dst/runs" -name status.json 2>/dev/null | wc -l) runs with a status, $(find "$dst" -name '*.partial' | wc -l) partial cache entries, copied to $dst"
