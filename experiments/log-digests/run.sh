#!/usr/bin/env bash
# Do logs collected by today's code equal, topic by topic, those of the code before the product redesign for the
# same seeds? The older code (3f5d3dd, 2026-12-21) ran cv2.warpAffine itself, so it runs here beside OpenCV 4
# (what it was measured with; today's heuristic turns its maps as OpenCV 4 does whichever OpenCV is installed).
#   bash experiments/log-digests/run.sh [EPISODES] [OUT]      (default: 120 /tmp/log-digests)
set -euo pipefail
episodes=${1:-120}
out=${2:-/tmp/log-digests}
commit=3f5d3dd
mkdir -p "$out"
[ -d "$out/old" ] || git worktree add --detach "$out/old" "$commit"
[ -d "$out/cv4" ] || python -m pip install -q --no-deps --target "$out/cv4" opencv-python-headless==4.11.0.86
args=(--policy heuristic --episodes "$episodes" --objects random-train --seed 0 --workers 1 --sim.scene.layout pile
      --no-progress)
rm -f "$out"/before.* "$out"/after.*
PYTHONPATH="$out/cv4:$out/old/src" python -m hybridgrasp.cli collect "${args[@]}" --out "$out/before.mcap" >/dev/null
hybridgrasp collect "${args[@]}" --out "$out/after.mcap" >/dev/null
hybridgrasp logs info --digest "$out/before.mcap" "$out/after.mcap" | tee "$(dirname "$0")/digests.txt"
git worktree remove --force "$out/old"
