#!/usr/bin/env bash
# The headline tables on the final seeds, each configuration once (`evaluate --final` appends to docs/ledger.jsonl):
# the equivariant learner's three development runs (chosen on development seeds: experiments/equivariant-learner)
# and the baselines that need no training. Outcomes (what `evaluate paired` reads) under experiments/final-set/;
# the MCAP logs stay out of the repository (.gitignore).
#   bash experiments/final-set/run.sh RUNS      (RUNS: the folder of the equi-s0, equi-s1, equi-s2 runs)
set -euo pipefail
runs=${1:-runs/dev}
out=experiments/final-set
piles=(--sim.scene.layout pile --trials 100 --seeds 5 --no-progress)
single=(--objects ../shared/ycb --no-progress)   # Table 1 protocol: n = 50 and 100, 5 seeds

# random-test piles of 5 (held-out objects)
hybridgrasp evaluate --final --policy heuristic --policy random --policy oracle "${piles[@]}" --objects random-test \
    --out "$out/clutter-random-test/baselines"
for s in 0 1 2; do
    hybridgrasp evaluate --final --policy "equi-s$s:equi=$runs/equi-s$s" "${piles[@]}" --objects random-test \
        --out "$out/clutter-random-test/equi-s$s"
done
# the ceiling (2026-12-25; 32 min on one worker, niced beside three other jobs)
hybridgrasp evaluate --final --policy search "${piles[@]}" --objects random-test --out "$out/clutter-random-test/search"
# Table 1: single YCB-8 objects (transfer for the learner: it never saw them)
hybridgrasp evaluate --final --policy heuristic --policy random --policy oracle "${single[@]}" \
    --out "$out/table1-ycb/baselines"
for s in 0 1 2; do
    hybridgrasp evaluate --final --policy "equi-s$s:equi=$runs/equi-s$s" "${single[@]}" --out "$out/table1-ycb/equi-s$s"
done
# YCB-8 piles of 5 (transfer)
hybridgrasp evaluate --final --policy heuristic "${piles[@]}" --objects ../shared/ycb \
    --out "$out/clutter-ycb/heuristic"
for s in 0 1 2; do
    hybridgrasp evaluate --final --policy "equi-s$s:equi=$runs/equi-s$s" "${piles[@]}" --objects ../shared/ycb \
        --out "$out/clutter-ycb/equi-s$s"
done
# the learner, polyak (chosen 2026-12-25): each training run on the three benchmarks
for s in 0 1 2; do
    bash experiments/final-set/learner.sh "polyak-s$s" "$runs/polyak-s$s" equi
done
# the learner at its whole 2000-grasp budget (chosen on development seeds 2026-12-25, screen.md), three runs
# (bash experiments/equivariant-learner/run.sh polyak runs/dev 2000 polyak2000)
for s in 0 1 2; do
    bash experiments/final-set/learner.sh "polyak2000-s$s" "$runs/polyak2000-s$s" equi
done
# the paper's learners (2026-12-25): three training runs each from one heuristic log (baselines.py), each once
python experiments/final-set/baselines.py collect --workers 2
python experiments/final-set/baselines.py ggcnn --seeds 0 1 2
python experiments/final-set/baselines.py hpg --seeds 0 1 2
for s in 0 1 2; do   # on 2026-12-25
    bash experiments/final-set/learner.sh "ggcnn-s$s" "runs/base/ggcnn-s$s" ggcnn
    bash experiments/final-set/learner.sh "hpg-s$s" "runs/base/hpg-s$s" hpg
done
# Vanilla-PG, one run, branched from H-PG run s0's first phase (2026-12-25)
python experiments/final-set/baselines.py vpg --seeds 0
bash experiments/final-set/learner.sh vpg-s0 runs/base/vpg-s0 vpg
# the actor-critic, one run (trained and evaluated on 2026-12-25)
python experiments/final-set/baselines.py hac --seeds 0
bash experiments/final-set/learner.sh hac-s0 runs/base/hac-s0 hac
# the paper's recipe as written (sections 3-4: online from scratch on single built-in objects), one run each
# (trained and evaluated on 2026-12-25)
hybridgrasp train hpg --recipe paper --seed 0 --threads 1 --out runs/base/hpg-paper-s0 --resume
hybridgrasp train vpg --recipe paper --seed 0 --threads 1 --out runs/base/vpg-paper-s0 --resume
bash experiments/final-set/learner.sh hpg-paper-s0 runs/base/hpg-paper-s0 hpg
bash experiments/final-set/learner.sh vpg-paper-s0 runs/base/vpg-paper-s0 vpg
# the references on YCB-8 piles (2026-12-25)
hybridgrasp evaluate --final --policy random --policy oracle "${piles[@]}" --objects ../shared/ycb \
    --out "$out/clutter-ycb/baselines"
hybridgrasp evaluate --final --policy search "${piles[@]}" --objects ../shared/ycb --out "$out/clutter-ycb/search"
python experiments/headline-tables/tables.py docs/ledger.jsonl
bash experiments/final-set/paired.sh   # the paired comparisons docs/results.md cites, to paired.txt
