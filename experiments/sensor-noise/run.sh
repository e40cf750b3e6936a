#!/usr/bin/env bash
# How much do the planners lose to a structured-light sensor's noise (--sim.scene.depth-noise.sensor kinect),
# trained without it? The same 200 random-test piles of 5 as experiments/tilted-camera (development seeds), the
# heuristic and the shipped equivariant learner, against their clean-image rounds there.
#   bash experiments/sensor-noise/run.sh [OUT] [CLEAN]   (default: experiments/sensor-noise experiments/tilted-camera/above)
set -euo pipefail
if [ "${1:-}" = trained ]; then
    hybridgrasp evaluate --policy "equi-kinect:equi=$2" --sim.scene.layout pile --objects random-test --trials 100 \
        --seeds 2 --no-progress --sim.scene.depth-noise.sensor kinect --out experiments/sensor-noise/trained
    hybridgrasp evaluate paired experiments/sensor-noise/trained:equi-kinect experiments/sensor-noise/kinect:equi \
        > experiments/sensor-noise/paired-trained.txt
    exit 0
fi
out=${1:-experiments/sensor-noise}
clean=${2:-experiments/tilted-camera/above}
hybridgrasp evaluate --policy heuristic --policy equi --sim.scene.layout pile --objects random-test --trials 100 \
    --seeds 2 --no-progress --sim.scene.depth-noise.sensor kinect --out "$out/kinect"
for m in heuristic equi; do
    hybridgrasp evaluate paired "$out/kinect:$m" "$clean:$m" > "$out/paired-$m.txt"
done
# the learner trained with the sensor on (1500 own grasps, seed 0), on the same rounds under the sensor:
#   hybridgrasp train equi --seed 0 --grasps 1500 --threads 1 --sim.scene.depth-noise.sensor kinect \
#       --out runs/dev/equi-kinect-s0
#   bash experiments/sensor-noise/run.sh trained runs/dev/equi-kinect-s0
