#!/bin/bash
# The oracle planner seeing a known error (docs/results/planner-pilots/README.md,
# "A planner with a known error"): phi +0.3, seeds 0-9, the sessions' planner.
# Writes KIND-HORIZON-SD.json (the `sim eval --json` row) and .log (one line per episode).
T=${T:-transam}
one() { # kind horizon sd [field length]; file names say kind (field length), horizon, sd
  name=$1${4:+$4}-h$2-$3
  $T sim eval --policy oracle --phi 0.3 --episodes 10 --threads 1 --horizon $2 \
     --oracle-noise $3 --oracle-noise-kind $1 ${4:+--oracle-noise-length $4} \
     --json > $name.json 2> $name.log
}
one fresh 3 0 &
one fresh 1 0; wait
for sd in 0.01 0.02 0.05 0.1; do
  one fresh 3 $sd &
  one field 3 $sd; wait
done
one fresh 1 0.02 &
one field 1 0.02; wait
# a field 10x longer: one bias shared by a whole plan's samples
one field 3 0.02 0.5 &
one field 3 0.05 0.5; wait
