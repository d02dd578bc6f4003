#!/bin/bash
# The instrument grid: what the closed-loop instrument brought to nuPlan's letter (realised-
# acceleration comfort, nuPlan's fault and TTC rules, lane speed limits, one perception range,
# the free-flow progress reference, PDM-Closed as published, reactive traffic) says of the grid's
# policies, in resumable `pioformer compare` passes judged by the default experiment file. After
# each pass the episode lines, the summary, the comparison and the report are copied here
# (committed by hand). Run from the repository root: `results/instrument-grid/grid.sh [PASS]`
# starts at PASS (an episode already in a run directory is skipped, never run twice).
# Environment: RUNS (run directories, default runs/), WORKERS (episode processes, default 2),
# PIOFORMER (the CLI, default `pioformer`), MAX_STEPS (a smoke test of the script, never the grid).
#
# - pdm-old: PDM-Closed as the port before the published method (its package at commit 723cb67 in a
#   worktree of the grid's own commit, made by old-port-tree.sh) on the five strong scenes x 50 seeds;
# - default-50: idm, cv-planner, ctn-planner, pioformer-planner, oracle-planner, pdm-closed on the
#   five strong scenes x 50 seeds, default traffic (its pdm-closed episodes are the new method's
#   side of pdm-old's pairs);
# - reactive-20: the same policies and scenes x 20 seeds in reactive traffic, a run directory of
#   its own (a run directory holds one traffic mode);
# - pdm-before-after: the old port against the new method, paired by seed.
# Seeds from 100000 (no dataset uses them), the same seeds for every policy (paired).
set -u
export OMP_NUM_THREADS=1 SDL_VIDEODRIVER=offscreen MPLBACKEND=Agg
cd "$(git rev-parse --show-toplevel)" || exit 1
ROOT=$PWD
RUNS=${RUNS:-runs}
case $RUNS in /*) ;; *) RUNS=$ROOT/$RUNS ;; esac
WORKERS=${WORKERS:-2}
PIOFORMER=${PIOFORMER:-pioformer}
OUT=results/instrument-grid
SEED=100000
STRONG=roundabout,intersection,intersection-dense,roundabout-dense,highway-cutin
POLICIES=idm,cv-planner,ctn-planner,pioformer-planner,oracle-planner,pdm-closed
FROM=${1:-pdm-old}
STARTED=0

keep() {  # run directory, destination: what is committed (the episode lines, the comparison, the report)
  mkdir -p "$2/report_files"
  cp "$1"/episodes.jsonl "$1"/summary.json "$1"/comparison.json "$1"/report.md "$2"/ 2>/dev/null
  cp "$1"/report_files/* "$2"/report_files/ 2>/dev/null || true
}

start() {  # label: whether this pass runs
  [ "$1" = "$FROM" ] && STARTED=1
  [ $STARTED = 1 ] && echo "=== pass $1 start $(date -u +%FT%TZ)"
  [ $STARTED = 1 ]
}

if start pdm-old; then
  tree=$RUNS/pdm-old-tree
  [ -d "$tree" ] || results/instrument-grid/old-port-tree.sh "$tree" || exit 1
  (cd "$tree" && /usr/bin/time -f "wall %e s" python -m sim.cli compare --scenarios $STRONG --policies pdm-closed \
    --episodes 50 --seed $SEED --out "$RUNS/instrument-pdm-old" --workers "$WORKERS" \
    ${MAX_STEPS:+--max-steps $MAX_STEPS}) || exit 1
  keep "$RUNS/instrument-pdm-old" $OUT/pdm-old
fi
for traffic in default reactive; do
  label=default-50 episodes=50 run=$RUNS/instrument-grid dest=$OUT
  if [ $traffic = reactive ]; then label=reactive-20 episodes=20 run=$RUNS/instrument-grid-reactive dest=$OUT/reactive; fi
  if start $label; then
    /usr/bin/time -f "wall %e s" "$PIOFORMER" compare --traffic $traffic --scenarios $STRONG --policies $POLICIES \
      --episodes $episodes --seed $SEED --out "$run" --workers "$WORKERS" ${MAX_STEPS:+--max-steps $MAX_STEPS} || exit 1
    keep "$run" "$dest"
  fi
done
if start pdm-before-after; then
  "$PIOFORMER" before-after "$RUNS/instrument-pdm-old" "$RUNS/instrument-grid" --policy pdm-closed \
    --out $OUT/pdm-before-after || exit 1
fi
if [ $STARTED = 0 ]; then
  echo "grid.sh: unknown pass '$FROM'; passes: pdm-old default-50 reactive-20 pdm-before-after" >&2
  exit 2
fi
