#!/bin/bash
# CEM's five Table I sources, learned exactly as `experiment table1` learns them; the
# experiment is stopped once they are written (its sessions are not needed).
S=${SCRATCH:?set SCRATCH to a scratch directory}
T=$S/transam
mkdir -p $S/cem-exp
echo "$(date -u +%T) start sources" >> $S/sources.log
nice -n 19 $T experiment table1 --seeds 1 --threads 1 --out $S/cem-exp > $S/cem-exp.out 2> $S/cem-exp.err &
pid=$!
while kill -0 $pid 2>/dev/null; do
  n=$(ls $S/cem-exp/sources/*.safetensors 2>/dev/null | wc -l)
  if [ "$n" -ge 5 ] && grep -q "episodes\]" $S/cem-exp.err; then kill $pid; break; fi
  sleep 2
done
wait $pid
echo "$(date -u +%T) end sources" >> $S/sources.log
