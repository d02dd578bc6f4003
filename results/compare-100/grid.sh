#!/bin/bash
# The compare-100 grid of issue 13, in resumable passes; after each pass episodes.jsonl is copied
# to results/compare-100/ (committed by hand). Run from /work/main. `grid.sh PASS` starts at that
# pass (finished passes would only be skipped, but each still rebuilds the comparison: minutes).
set -u
export OMP_NUM_THREADS=1 SDL_VIDEODRIVER=offscreen MPLBACKEND=Agg
. /work/main/.venv/bin/activate
RUN=/work/runs/compare-100
MAIN=pioformer-planner,ctn-planner,cv-planner,pdm-closed,idm
EXTRA=oracle-planner,pdm-closed-pioformer,pioformer-planner-dipp
STRONG=roundabout,intersection,intersection-dense,roundabout-dense,highway-cutin
FROM=${1:-main-10}
STARTED=0
pass() {  # label, scenarios, policies, episodes
  [ "$1" = "$FROM" ] && STARTED=1
  [ $STARTED = 1 ] || return 0
  echo "=== pass $1 start $(date -u +%FT%TZ)"
  /usr/bin/time -f "wall %e s" pioformer compare --scenarios "$2" --policies "$3" --episodes "$4" --seed 100000 --out $RUN --workers 2
  mkdir -p /work/main/results/compare-100
  cp $RUN/episodes.jsonl /work/main/results/compare-100/episodes.jsonl
  echo "=== pass $1 end $(date -u +%FT%TZ) episodes $(wc -l < $RUN/episodes.jsonl)"
}
pass main-10 all $MAIN 10
pass extra-10 $STRONG $EXTRA 10
pass main-20 all $MAIN 20
pass extra-20 $STRONG $EXTRA 20
pass main-50 all $MAIN 50
pass extra-50 $STRONG $EXTRA 50
pass main-100 all $MAIN 100
