#!/usr/bin/env bash
# Do grasps planned from a tilted RGB-D camera's reprojected view succeed as often as those planned from above?
# The same 200 random-test piles of 5 (development seeds: evaluate's default base, 100 rounds x 2 seeds), the
# heuristic and the shipped equivariant learner, once from the top-down training camera and once from a 640 x 480
# camera with a 60 degree vertical field of view 0.8 m from the bin centre, 30 degrees off vertical.
#   bash experiments/tilted-camera/run.sh [OUT]        (default: experiments/tilted-camera)
set -euo pipefail
out=${1:-experiments/tilted-camera}
common=(--policy heuristic --policy equi --sim.scene.layout pile --objects random-test --trials 100 --seeds 2
        --no-progress)
hybridgrasp evaluate "${common[@]}" --out "$out/above"
hybridgrasp evaluate "${common[@]}" --sim.scene.view.position 0 -0.4 0.6928 --sim.scene.view.width 640 \
    --sim.scene.view.height 480 --sim.scene.view.fov-deg 60 --out "$out/tilted"
for m in heuristic equi; do
    hybridgrasp evaluate paired "$out/tilted:$m" "$out/above:$m" > "$out/paired-$m.txt"
done
