#!/usr/bin/env bash
# What does each bonus pay for a turn, and for a free, partial or blocked forward step, in open space and near
# walls, at initialisation and after training at the benchmark budget (51,200 steps) and 4x it?
#
#   experiments/bonus-probe/run.sh      (from any folder; RUNS=... to keep the run folders elsewhere;
#                                        WITH_4X=0 leaves out the 4x run, the longest)
#
# Trains seed 0 of EME, EME-Static, EME-EP, RIDE without its episodic term and NovelD at the benchmark budget
# (`eme-nav train` at the README's defaults: Table 8's GRU policy, 8 envs, the train split, reward-free) and
# EME at 4x; a run whose checkpoint is there is skipped. A million-step EME run (the one timed in
# docs/benchmarks.md#a-million-steps, same command) is probed too when $RUNS/eme_1m holds it. Then probes the
# trained bonuses with 10° and 30° turns, and every bonus at its initialisation at 64 and 256 px, on the train
# and test houses; the outputs and the commands go to results/bonus-probe/.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
cd "$ROOT"
EME=.venv/bin/eme-nav
RUNS="${RUNS:-runs/bonus-probe}"     # ignored by git
OUT=results/bonus-probe
mkdir -p "$RUNS" "$OUT"
: > "$OUT/commands.txt"

record() { echo "$*" | sed "s#$RUNS#RUNS#g" >> "$OUT/commands.txt"; }
log() { record "$@"; "$@"; }

train() {  # name bonus steps (a run trained already is listed, not trained again)
    local cmd=("$EME" train --bonus "$2" --scenes train --total-steps "$3" --seed 0 --out "$RUNS/$1" --overwrite --quiet)
    if [ -f "$RUNS/$1/ckpt.pt" ]; then record "${cmd[@]}"; else log "${cmd[@]}"; fi
}

train eme_1x eme 51200
train eme-static_1x eme-static 51200
train eme-ep_1x eme-ep 51200
train ride-noep_1x ride-noep 51200
train noveld_1x noveld 51200
trained=("$RUNS"/eme_1x "$RUNS"/eme-static_1x "$RUNS"/eme-ep_1x "$RUNS"/ride-noep_1x "$RUNS"/noveld_1x)
if [ "${WITH_4X:-1}" = 1 ]; then
    train eme_4x eme 204800
    trained+=("$RUNS/eme_4x")
fi
if [ -f "$RUNS/eme_1m/ckpt.pt" ]; then  # made by hand, not by this script
    record "$EME" train --bonus eme --scenes train --total-steps 1000000 --seed 0 --out "$RUNS/eme_1m"
    trained+=("$RUNS/eme_1m")
fi
log "$EME" probe-bonus "${trained[@]}" --scenes train test --turn-angles 10 30 --out "$OUT/trained" --overwrite
log "$EME" probe-bonus --init eme eme-static eme-ep ride-noep noveld --resolutions 64 256 --scenes train test \
    --turn-angles 10 30 --out "$OUT/init" --overwrite
