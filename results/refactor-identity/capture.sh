#!/usr/bin/env bash
# Capture the numbers a refactor must not change: bash capture.sh CODE_TREE OUT
# (a dataset's first shard, the shipped predictor's evaluation, 55 closed-loop episodes).
set -euo pipefail
CODE=$(cd "$1" && pwd); mkdir -p "$2"; OUT=$(cd "$2" && pwd)
export PYTHONPATH=$CODE OMP_NUM_THREADS=1 SDL_VIDEODRIVER=offscreen MPLBACKEND=Agg
cd "$CODE"
mkdir -p "$OUT"
python -m sim.cli generate --scenarios highway --episodes 1 --seed 0 --out "$OUT/data-first" --no-progress
python -m sim.cli generate --scenarios roundabout,intersection --episodes 1 --seed 9 --out "$OUT/data-eval" --no-progress
python -m sim.cli evaluate --data "$OUT/data-eval" --split test --predictor pioformer --json "$OUT/eval-pioformer.json"
python -m sim.cli run --scenarios highway,merge-dense,roundabout,intersection,highway-cutin \
  --policies pioformer-planner,ctn-planner,cv-planner,static-planner,pioformer-planner-dipp,oracle-planner,pdm-closed,pdm-closed-pioformer,idm \
  --episodes 1 --seed 100000 --out "$OUT/run-a" --workers 2 --no-report
python -m sim.cli run --scenarios highway,merge-dense,roundabout,intersection,highway-cutin \
  --policies pioformer-planner,pdm-closed --episodes 1 --seed 100001 --out "$OUT/run-b" --workers 2 --no-report
echo done
