#!/usr/bin/env bash
# The equivariant learner on development seeds: three training runs of a recipe, each evaluated greedily every
# 200 own grasps on 50 random-test piles of 5 (base seed 160000), the baselines on the same rounds, and the curve.
#   bash experiments/equivariant-learner/run.sh [RECIPE] [OUT] [GRASPS] [LABEL]
# (default: equi runs/dev 1500 RECIPE; the runs are OUT/LABEL-sN, the curve curve-LABEL.png), e.g. the learner:
#   bash experiments/equivariant-learner/run.sh polyak runs/dev 2000 polyak2000
set -euo pipefail
recipe=${1:-equi}
out=${2:-runs/dev}
grasps=${3:-1500}
label=${4:-$recipe}
for seed in 0 1 2; do
    hybridgrasp train equi --recipe "$recipe" --seed "$seed" --grasps "$grasps" --eval-rounds 50 --threads 1 \
        --out "$out/$label-s$seed" --resume --no-progress &
done
wait
# the same 50 rounds (evaluate's column n = 50 plays base seed seed_base + 50000)
hybridgrasp evaluate --policy heuristic --policy search --sim.scene.layout pile --objects random-test \
    --trials 50 --seeds 1 --seed-base 110000 --out "$out/curve-baselines" --no-progress
# GGCNN's and H-PG's trained runs (experiments/final-set/baselines.py) on the same rounds, each method's mean a line
learners=()
for s in 0 1 2; do learners+=(--policy "ggcnn-s$s:ggcnn=runs/base/ggcnn-s$s" --policy "hpg-s$s:hpg=runs/base/hpg-s$s"); done
hybridgrasp evaluate "${learners[@]}" --sim.scene.layout pile --objects random-test --trials 50 --seeds 1 \
    --seed-base 110000 --out "$out/curve-learners" --no-progress
hybridgrasp train curves "$out/$label-s0" "$out/$label-s1" "$out/$label-s2" \
    --baseline "heuristic=$out/curve-baselines" --baseline "search=$out/curve-baselines" \
    --baseline "ggcnn=$out/curve-learners" --baseline "hpg=$out/curve-learners" \
    --out "experiments/equivariant-learner/curve-$label.png"
