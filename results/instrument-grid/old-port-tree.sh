#!/bin/bash
# The tree the pdm-old pass runs: this grid's commit with PDM-Closed as it was ported before the
# published method (the sim/loop/policies/pdm_closed package of commit 723cb67) and, as private
# modules of that package, the four rule forms only the port used and that later left sim/rules
# (at_fault_overlaps, ttc_violations, overspeed_scores, DrivableArea, copied from 723cb67 unchanged).
# Everything else (scenes, lane speed limits, perception, metrics, traffic) is the grid's own, so
# pdm-old against default-50's pdm-closed isolates the planner. 723cb67 itself does not run: it
# is a merge point whose run directory code imports a module that landed later.
# Usage: results/instrument-grid/old-port-tree.sh TREE [BASE_COMMIT]
set -eu
TREE=$1
BASE=${2:-$(git rev-parse HEAD)}
OLD=723cb67
P=sim/loop/policies/pdm_closed
[ -d "$TREE" ] && { echo "old-port-tree.sh: $TREE exists" >&2; exit 2; }
git worktree add --detach "$TREE" "$BASE" >/dev/null
cd "$TREE"
rm -rf $P
git archive $OLD $P | tar x
git show $OLD:sim/rules/collisions.py > $P/old_collisions.py
git show $OLD:sim/rules/ttc.py | sed 's/^from sim.rules.collisions import/from sim.loop.policies.pdm_closed.old_collisions import/' > $P/old_ttc.py
git show $OLD:sim/rules/speed_limit.py > $P/old_speed_limit.py
git show $OLD:sim/rules/drivable_area.py > $P/old_drivable_area.py
sed -i 's/^from sim.rules.collisions import at_fault_overlaps/from sim.loop.policies.pdm_closed.old_collisions import at_fault_overlaps/;
        s/^from sim.rules.drivable_area import DrivableArea/from sim.loop.policies.pdm_closed.old_drivable_area import DrivableArea/;
        s/^from sim.rules.speed_limit import overspeed_scores/from sim.loop.policies.pdm_closed.old_speed_limit import overspeed_scores/;
        s/^from sim.rules.ttc import ttc_violations/from sim.loop.policies.pdm_closed.old_ttc import ttc_violations/' $P/scorer.py $P/policy.py
git add -A $P && git -c user.name=grid -c user.email=grid@localhost commit -q -m "PDM-Closed as ported before the published method ($OLD), on $BASE"
echo "$TREE at $(git rev-parse --short HEAD): $BASE with the old PDM-Closed port"
