#!/usr/bin/env bash
# One training run of a learner on the three headline benchmarks' final seeds, each configuration once
# (`evaluate --final` appends to docs/ledger.jsonl; a second final evaluation of the same weights is refused):
#   bash experiments/final-set/learner.sh LABEL RUN [POLICY]
# e.g. bash experiments/final-set/learner.sh polyak-s0 runs/dev/polyak-s0 equi
# (LABEL names the rows, METHOD-sN: the tables average a method's runs; POLICY: the planner reading RUN.)
set -euo pipefail
label=$1
run=$2
policy=${3:-equi}
out=experiments/final-set
piles=(--sim.scene.layout pile --trials 100 --seeds 5 --no-progress)
hybridgrasp evaluate --final --policy "$label:$policy=$run" "${piles[@]}" --objects random-test \
    --out "$out/clutter-random-test/$label"
hybridgrasp evaluate --final --policy "$label:$policy=$run" "${piles[@]}" --objects ../shared/ycb \
    --out "$out/clutter-ycb/$label"
hybridgrasp evaluate --final --policy "$label:$policy=$run" --objects ../shared/ycb --no-progress \
    --out "$out/table1-ycb/$label"
