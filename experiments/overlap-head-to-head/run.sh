#!/usr/bin/env bash
# Does --overlap (the next rollout collected beside the update, a one-update policy lag) change what the
# agents learn? Two benchmarks of EME, NovelD and random, 5 seeds at the benchmark budget, identical but for
# --overlap, then the comparison row: each method with --overlap against itself without.
#
#   experiments/overlap-head-to-head/run.sh        (from any folder; paths are relative to this script's
#                                                   folder or the repository root; rerun to resume)
#
# Both stages run on the code of campaign.json's code_commit, checked out in a git worktree under the ignored
# runs/ folder, with the repository's own venv (.venv, the README's install). A stage whose summary.json is
# in results/overlap-head-to-head/<stage>/ is done and skipped; its finished jobs are added to the archive.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
setting() { python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))[sys.argv[2]])' "$HERE/campaign.json" "$1"
}
COMMIT="$(setting code_commit)"
WORK="$ROOT/$(setting work_folder)"
RESULTS="$ROOT/$(setting results)"
ARCHIVE="$ROOT/$(setting jobs_archive)"
CODE="$WORK/code"
PY="$ROOT/.venv/bin/python"
# eme-nav as the worktree's code (PYTHONPATH) or the repository's own install runs it
eme() { "$PY" -c 'import sys; from eme_nav.cli import main; sys.exit(main())' "$@"; }

mkdir -p "$WORK" "$RESULTS"
[ -d "$CODE" ] || git -C "$ROOT" worktree add --detach "$CODE" "$COMMIT"
[ -f "$ARCHIVE" ] && eme jobs restore "$ARCHIVE" "$WORK"
COMMON="--methods eme,noveld,random --seeds 5 --total-steps 51200 --workers 2 --sps-rounds 0 --quiet"

# stage NAME BENCH_EXPLORE_ARGS...: run one benchmark unless results/ has its summary, then keep it
stage() {
    local name=$1
    shift
    [ -f "$RESULTS/$name/summary.json" ] && return 0
    (cd "$CODE" && PYTHONPATH="$CODE" eme bench explore $COMMON "$@" --out "../$name")
    mkdir -p "$RESULTS/$name"
    cp "$WORK/$name/summary.json" "$WORK/$name/summary.md" "$RESULTS/$name/"
    (cd "$ROOT" && eme jobs store "$WORK" "$ARCHIVE" --relative-to "$CODE")
}

stage in_turn
stage overlap --overlap
(cd "$ROOT" && eme jobs ablation "$RESULTS/in_turn" \
    --row overlap "$RESULTS/overlap" eme,noveld,random \
    --json "$RESULTS/overlap_row.json" --plot "$RESULTS/overlap_row.png")
echo "both stages and the row are in $(setting results)"
