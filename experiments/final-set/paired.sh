#!/usr/bin/env bash
# The paired comparisons of docs/results.md on the final seeds, from the outcomes under experiments/final-set/:
# each learner's runs against the heuristic one by one and pooled (Vanilla-PG, the actor-critic and H-PG by the
# paper's recipe: one run each), and the equivariant learner against GGCNN and H-PG run by run (polyak2000-sN, at
# the learner's 2000 grasps, and polyak-sN, at 1500, against ggcnn-sN and hpg-sN) and pooled. Writes the summaries
# to paired.txt.
#   bash experiments/final-set/paired.sh
set -euo pipefail
out=experiments/final-set
summary() {   # one pair: its first four lines; several: the pooled lines
    if [ $# -eq 2 ]; then hybridgrasp evaluate paired "$@" | sed -n '1,4p'
    else echo "pooled: $*"; hybridgrasp evaluate paired "$@" | grep -E '^  (cleared|emptied):'; fi
    echo
}
by_run() {   # A B with {s} for the run: runs 0, 1, 2 one by one (A-sN against B-sN, or B alone), then pooled
    local pooled=() s
    for s in 0 1 2; do
        summary "${1//\{s\}/$s}" "${2//\{s\}/$s}"
        pooled+=("${1//\{s\}/$s}" "${2//\{s\}/$s}")
    done
    summary "${pooled[@]}"
}
{
for bench in clutter-random-test clutter-ycb; do
    d=$out/$bench
    heuristic=$d/baselines:heuristic
    [ "$bench" = clutter-ycb ] && heuristic=$d/heuristic
    echo "## $bench"
    for method in ggcnn hpg polyak polyak2000; do
        by_run "$d/$method-s{s}" "$heuristic"
    done
    summary "$d/vpg-s0" "$heuristic"   # Vanilla-PG: one run
    summary "$d/hac-s0" "$heuristic"   # the actor-critic: one run
    summary "$d/hpg-paper-s0" "$heuristic"   # H-PG by the paper's recipe: one run
    summary "$d/vpg-paper-s0" "$heuristic"   # Vanilla-PG by the paper's recipe: one run
    for learner in polyak2000 polyak; do
        for baseline in ggcnn hpg; do
            by_run "$d/$learner-s{s}" "$d/$baseline-s{s}"
        done
    done
done
d=$out/table1-ycb
echo "## table1-ycb"
for run in ggcnn-s0 ggcnn-s1 ggcnn-s2 hpg-s0 hpg-s1 hpg-s2 vpg-s0 hac-s0 hpg-paper-s0 vpg-paper-s0 polyak-s0 polyak-s1 polyak-s2 \
        polyak2000-s0 polyak2000-s1 polyak2000-s2; do
    hybridgrasp evaluate paired "$d/$run" "$d/baselines:heuristic" | grep -E '^paired|^  all'; echo
done
for learner in polyak2000 polyak; do
    for s in 0 1 2; do
        for baseline in ggcnn hpg; do
            hybridgrasp evaluate paired "$d/$learner-s$s" "$d/$baseline-s$s" | grep -E '^paired|^  all'; echo
        done
    done
done
} > "$out/paired.txt"
