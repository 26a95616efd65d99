#!/usr/bin/env bash
# At which PointGoal difficulty does PPO alone, at the benchmark budget (51,200 steps, Table 8's policy),
# succeed on 10-40 % of the test episodes with habitat's dense reward? And the sparse reward, random and the
# shortest-path oracle at the same difficulty.
#
#   experiments/goal-difficulty/run.sh [STAGE...]     (from any folder; default: every stage in turn)
#
# A stage is a difficulty (the geodesic range of the episodes, in training and in the test set) and a reward.
# Each makes its test episodes (25 per test house, seed 0) with `eme-nav episodes`, then runs `bench explore`
# on the task with PPO alone, random and the oracle; its summary goes to results/goal-difficulty/<stage>/ with
# the commands. A stage whose summary is there is skipped; a stage cut off resumes (bench explore's resume).
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
EME="$ROOT/.venv/bin/eme-nav"
WORK="$ROOT/runs/goal-difficulty"        # ignored by git: the benchmarks' run folders
RESULTS="$ROOT/results/goal-difficulty"
SEEDS="${SEEDS:-2}"

# stage name -> reward, min and max geodesic (metres)
declare -A STAGES=(
    [dense_1-3m]="dense 1 3"
    [dense_3-6m]="dense 3 6"
    [dense_1-30m]="dense 1 30"
    [sparse_1-3m]="sparse 1 3"
    [sparse_3-6m]="sparse 3 6"
    [eme-script_1-3m]="eme-script 1 3"
    [eme-script_3-6m]="eme-script 3 6"
)
ORDER=(dense_1-3m dense_3-6m dense_1-30m sparse_1-3m sparse_3-6m eme-script_1-3m eme-script_3-6m)

run_stage() {
    local stage=$1 reward lo hi
    read -r reward lo hi <<<"${STAGES[$stage]}"
    local out="$RESULTS/$stage" episodes="$WORK/episodes/pointnav_test_${lo}-${hi}m.json.gz"
    [ -f "$out/summary.json" ] && { echo "$stage: done"; return; }
    mkdir -p "$WORK/episodes" "$out"
    local make=("$EME" episodes --task pointgoal --scenes test --per-scene 25 --seed 0
                --min-geodesic "$lo" --max-geodesic "$hi" --out "$episodes")
    [ -f "$episodes" ] || "${make[@]}"
    local bench=("$EME" bench explore --task pointgoal --reward "$reward" --min-geodesic "$lo" --max-geodesic "$hi"
                 --methods none,random,shortest-path --seeds "$SEEDS" --episodes 10 --test-episodes "$episodes"
                 --eval-points 0 --sps-rounds 0 --workers 2 --quiet --out "$WORK/$stage")
    "${bench[@]}" > /dev/null
    for f in summary.json summary.md; do sed "s#$ROOT/##g" "$WORK/$stage/$f" > "$out/$f"; done  # relative paths
    {
        echo "code: $(git -C "$ROOT" rev-parse --short HEAD)"
        echo "finished: $(date -u +%Y-%m-%dT%H:%M:%SZ)"
        echo "episodes: ${make[*]#"$ROOT/"}"
        echo "benchmark: ${bench[*]#"$ROOT/"}"
    } | sed "s#$ROOT/##g" > "$out/commands.txt"
    echo "$stage: $(grep -m1 '^| none ' "$out/summary.md")"
}

for stage in "${@:-${ORDER[@]}}"; do
    [ -n "${STAGES[$stage]:-}" ] || { echo "no stage $stage: choose from ${ORDER[*]}" >&2; exit 2; }
    run_stage "$stage"
done
