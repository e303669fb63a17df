#!/bin/bash
# Pilot queue: one process at a time, nice 19, one thread.
S=${SCRATCH:?set SCRATCH to a scratch directory}
T=$S/transam
cd $S/pilot
run() { # name, args...
  local name=$1; shift
  echo "$(date -u +%T) start $name: $*" >> queue.log
  /usr/bin/time -v -o $name.time-v.txt nice -n 19 $T sim difficulty --seeds 4 --threads 1 --json "$@" > $name.json 2> $name.log
  echo "$(date -u +%T) end $name rc=$?" >> queue.log
}
run cem-p03 --phi 0.3
run icem-p150-i3 --optimizer icem:population=150,iterations=3
run mppi-p125-i3-g100 --optimizer mppi:population=125,iterations=3,gamma=100
run icem-p90-i5 --optimizer icem:population=90,iterations=5
run mppi-p125-i3-g1000 --optimizer mppi:population=125,iterations=3,gamma=1000
run icem-p150-i3-e02 --optimizer icem:population=150,iterations=3,elite_ratio=0.2
run mppi-p125-i3-g10 --optimizer mppi:population=125,iterations=3,gamma=10
run icem-p110-i4 --optimizer icem:population=110,iterations=4
run mppi-p75-i5-g100 --optimizer mppi:population=75,iterations=5,gamma=100
echo "$(date -u +%T) pilot done" >> queue.log
