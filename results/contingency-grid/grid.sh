#!/bin/bash
# The contingency grid, in resumable `pioformer compare` passes, judged by the contingency
# experiment file (sim/evaluation/experiments/contingency.toml). After each pass the episode lines,
# the summary, the comparison and the report are copied here (committed by hand). Run from the
# repository root on any machine with the package installed: `results/contingency-grid/grid.sh
# [PASS]` starts at PASS (an episode already in a run directory is skipped, never run twice, but
# every pass rebuilds its comparison: minutes). Environment: RUNS (where the run directories
# live, default runs/), WORKERS (episode processes, default 2), PIOFORMER (the CLI, default
# `pioformer`), MAX_STEPS (cut every episode after this many steps: a smoke test of the script,
# never the grid).
#
# - strong: the five strong-level scenes x 100 seeds x the eight policies of the experiment;
# - other: highway, highway-dense, merge, merge-dense x 50 seeds x four policies;
# - reactive: the strong scenes in reactive background traffic x 50 seeds x four policies, in a
#   run directory of its own (a run directory holds one traffic mode).
# Seeds from 100000 (no dataset uses them), the same seeds for every policy (paired).
set -u
export OMP_NUM_THREADS=1 SDL_VIDEODRIVER=offscreen MPLBACKEND=Agg
cd "$(git rev-parse --show-toplevel)" || exit 1
RUNS=${RUNS:-runs}
WORKERS=${WORKERS:-2}
PIOFORMER=${PIOFORMER:-pioformer}
EXPERIMENT=sim/evaluation/experiments/contingency.toml
OUT=results/contingency-grid
SEED=100000
STRONG=roundabout,intersection,intersection-dense,roundabout-dense,highway-cutin
OTHER=highway,highway-dense,merge,merge-dense
STRONG_POLICIES=pioformer-contingency,ctn-contingency,pioformer-planner,cv-planner,oracle-planner,oracle-in-modes,pdm-closed,idm
OTHER_POLICIES=pioformer-contingency,pioformer-planner,pdm-closed,idm
REACTIVE_POLICIES=pioformer-contingency,cv-planner,oracle-planner,pdm-closed
FROM=${1:-strong-10}
STARTED=0

keep() {  # run directory, destination: what is committed (the episode lines, the comparison, the report)
  mkdir -p "$2/report_files"
  cp "$1"/episodes.jsonl "$1"/summary.json "$1"/comparison.json "$1"/report.md "$2"/
  cp "$1"/report_files/* "$2"/report_files/ 2>/dev/null || true
}

pass() {  # label, traffic, scenarios, policies, episodes
  [ "$1" = "$FROM" ] && STARTED=1
  [ $STARTED = 1 ] || return 0
  local run=$RUNS/contingency-grid dest=$OUT
  if [ "$2" = reactive ]; then run=$RUNS/contingency-grid-reactive dest=$OUT/reactive; fi
  echo "=== pass $1 start $(date -u +%FT%TZ)"
  /usr/bin/time -f "wall %e s" "$PIOFORMER" compare --experiment $EXPERIMENT --traffic "$2" --scenarios "$3" \
    --policies "$4" --episodes "$5" --seed $SEED --out "$run" --workers "$WORKERS" ${MAX_STEPS:+--max-steps $MAX_STEPS} || exit 1
  keep "$run" "$dest"
  echo "=== pass $1 end $(date -u +%FT%TZ) episodes $(wc -l < "$run"/episodes.jsonl)"
}

pass strong-10 default $STRONG $STRONG_POLICIES 10
pass other-10 default $OTHER $OTHER_POLICIES 10
pass reactive-10 reactive $STRONG $REACTIVE_POLICIES 10
pass strong-50 default $STRONG $STRONG_POLICIES 50
pass other-50 default $OTHER $OTHER_POLICIES 50
pass reactive-50 reactive $STRONG $REACTIVE_POLICIES 50
pass strong-100 default $STRONG $STRONG_POLICIES 100
if [ $STARTED = 0 ] && [ "$FROM" != report ]; then
  echo "grid.sh: unknown pass '$FROM'; passes: strong-10 other-10 reactive-10 strong-50 other-50 reactive-50 strong-100 report" >&2
fi
# The final reports, with the GIFs of the chosen episodes (from the logs in the run directories).
[ "$FROM" = report ] && STARTED=1
if [ $STARTED = 1 ]; then
  echo "=== report start $(date -u +%FT%TZ)"
  "$PIOFORMER" report $RUNS/contingency-grid --experiment $EXPERIMENT && keep $RUNS/contingency-grid $OUT
  "$PIOFORMER" report $RUNS/contingency-grid-reactive --experiment $EXPERIMENT && \
    keep $RUNS/contingency-grid-reactive $OUT/reactive
  echo "=== report end $(date -u +%FT%TZ)"
fi
