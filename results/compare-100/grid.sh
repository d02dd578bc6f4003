#!/bin/bash
# The compare-100 grid of issue 13, in resumable passes. After each pass episodes.jsonl, the
# comparison and the report are copied to results/compare-100/ (committed by hand). Run from
# /work/main. `grid.sh PASS` starts at that pass (finished passes would only be skipped, but each
# still rebuilds the comparison: minutes). The final report, with GIFs, is built last.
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
  keep
  echo "=== pass $1 end $(date -u +%FT%TZ) episodes $(wc -l < $RUN/episodes.jsonl)"
}
keep() {  # what is committed: the episode lines, the comparison and the report with its files
  OUT=/work/main/results/compare-100
  mkdir -p $OUT/report_files
  cp $RUN/episodes.jsonl $RUN/summary.json $RUN/comparison.json $RUN/report.md $OUT/
  cp $RUN/report_files/* $OUT/report_files/
}
pass main-10 all $MAIN 10
pass extra-10 $STRONG $EXTRA 10
pass main-20 all $MAIN 20
pass extra-20 $STRONG $EXTRA 20
pass main-50 all $MAIN 50
pass extra-50 $STRONG $EXTRA 50
pass main-100 all $MAIN 100
# The final report, with the GIFs of the chosen episodes (from the logs here; on a machine
# without them, re-simulated from their seeds).
if [ $STARTED = 1 ]; then
  echo "=== report start $(date -u +%FT%TZ)"
  pioformer report $RUN && keep
  echo "=== report end $(date -u +%FT%TZ)"
fi
