#!/usr/bin/env bash
# Issue 11's runs, one after another, each resumable (finished jobs are kept; a killed run resumes).
# Rerun this script to continue. Results: runs/h2h/*/summary.{json,md} and plots.
# runs/ is not kept between sessions: tools/issue11_jobs.py stores finished jobs under docs/results/jobs/ (save them
# and commit as they finish), this script puts them back first, and a stage whose summary is committed
# (docs/results/{clean,ablations/NAME,NAME}/summary.json) is skipped.
# The code is frozen at commit ee7988d in a git worktree, so that every job of these benchmarks runs the same
# code while main moves on; recreate it if missing:  git -C /work/main worktree add /work/h2h-code ee7988d
set -eu
cd /work/h2h-code  # the code frozen at ee7988d (a git worktree), so main can move on while this runs
export PYTHONPATH=/work/h2h-code
# the packages these runs use from 2026-12-17 on (a fresh install then gave random another trajectory in one test
# house than the earlier runs' venv had; docs/results.md, Ablations): a venv of exactly these, built if missing
VENV=/work/h2h-venv
if [ ! -x $VENV/bin/python ]; then python3 -m venv $VENV && $VENV/bin/pip install -q -r /work/main/tools/issue11_requirements.txt; fi
E="$VENV/bin/python -m eme_nav.cli"
SHARED="../shared/scenes/aws_small_house ../shared/scenes/willowgarage"
# the head-to-head's methods; the episodic-term ablations (ride-noep, noveld-noep) run at 3 seeds in step 2
ALL=eme,eme-static,eme-ep,icm,rnd,ride,noveld,e3b,liberty,random,frontier
COMMON="--steps 51200 --workers 2 --sps-rounds 0 --quiet"
RUNS=/work/main/runs/h2h
mkdir -p $RUNS
PYTHONPATH=/work/main /work/main/.venv/bin/python /work/main/tools/issue11_jobs.py restore /work/main/docs/results/jobs $RUNS
todo() { ! [ -f /work/main/docs/results/$1/summary.json ] && ! [ -f /work/main/docs/results/ablations/$1/summary.json ]; }  # no committed summary for stage $1
# 1. the head-to-head, reward-free, 5 seeds, clean training; every method also on the two real scans
todo clean && $E bench explore --methods $ALL --seeds 5 $COMMON --extra-test-scenes $SHARED --out /work/main/runs/h2h/clean
# (ordered by what each tells per hour of the 2 cores: the ablations first)
# 2. ablation rows, 3 seeds each: EME's metric trained as before issue 11 (4 steps, the latest rollout
#    only); EME with the feed-forward policy; the baselines at their Table 9 coefficients
todo ablate_metric && $E bench explore --methods eme,random --seeds 3 $COMMON --bonus-option updates=4 --bonus-option replay=1024 \
    --out /work/main/runs/h2h/ablate_metric
todo ablate_noep && $E bench explore --methods ride-noep,noveld-noep,random --seeds 3 $COMMON --out /work/main/runs/h2h/ablate_noep
todo ablate_feedforward && $E bench explore --methods eme,noveld,random --seeds 3 $COMMON --feed-forward --out /work/main/runs/h2h/ablate_feedforward
todo ablate_coef_0.1 && $E bench explore --methods rnd,ride,e3b,random --seeds 3 $COMMON --bonus-coef 0.1 --out /work/main/runs/h2h/ablate_coef_0.1
todo ablate_coef_0.005 && $E bench explore --methods icm,random --seeds 3 $COMMON --bonus-coef 0.005 --out /work/main/runs/h2h/ablate_coef_0.005
todo ablate_coef_0.05 && $E bench explore --methods liberty,random --seeds 3 $COMMON --bonus-coef 0.05 --out /work/main/runs/h2h/ablate_coef_0.05
# 3. the bonus normaliser's ablation row: EME and NovelD with the bonus added raw (coefficient 1, their Table 9
#    value), on ee7988d plus bench explore's --raw-bonus flag only (branch h2h-raw, defaults unchanged); recreate with
#    git -C /work/main worktree add /work/h2h-code-raw h2h-raw
todo ablate_raw_bonus && (cd /work/h2h-code-raw && PYTHONPATH=/work/h2h-code-raw $VENV/bin/python -m eme_nav.cli bench explore \
    --methods eme,noveld,random --seeds 3 $COMMON --raw-bonus --out /work/main/runs/h2h/ablate_raw_bonus)
# 4. the head-to-head trained with the Noisy-TV screen in every training house (before the 4x runs: its jobs take
#    ~10 minutes each with their evaluations, so a session's last half hour still finishes some, where a 4x job takes an hour)
#    (the two real scans were added on 2026-12-17 after the jobs had finished: bench explore evaluated only them)
todo tv && $E bench explore --methods $ALL --seeds 5 $COMMON --train-noisy-tv --extra-test-scenes $SHARED \
    --out /work/main/runs/h2h/tv
# 4b. the package control: EME and RND trained clean again, 5 seeds, in this venv. The Noisy-TV training ran in
#     it and the clean head-to-head in the earlier one, so "trained with the screen vs without" also compares
#     package versions; this row separates the two where the Noisy-TV comparison is resolved (EME, RND)
todo venv_control && $E bench explore --methods eme,rnd,random --seeds 5 $COMMON --out /work/main/runs/h2h/venv_control
# 5. four times the budget, with held-out curves
todo long && $E bench explore --methods eme,eme-static,eme-ep,noveld,e3b,random --seeds 3 --steps 204800 --workers 2 \
    --sps-rounds 0 --quiet --eval-points 6 --extra-test-scenes $SHARED --out /work/main/runs/h2h/long
echo done > /work/main/runs/h2h/DONE
