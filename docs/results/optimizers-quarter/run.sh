#!/bin/bash
# Issue 37 item 3: the K = 2 row and the scratch row of Table I with iCEM and MPPI.
# Usage: run.sh ICEM_SPEC MPPI_SPEC SEEDS...   (each pass: every setting, both optimisers)
S=${SCRATCH:?set SCRATCH to a scratch directory}
T=$S/transam
SRC=$S/cem-exp/sources
ICEM=$1; MPPI=$2; shift 2
Q=$S/quarter
mkdir -p $Q/icem $Q/mppi
log() { echo "$(date -u +%T) $*" >> $Q/queue.log; }
src() { local out=""; for p in "$@"; do out="$out${out:+,}$SRC/sim-$p.safetensors"; done; echo $out; }
# CEM's seed 0 on one K = 2 setting: must equal the committed table1-10seeds-term session.
if [ ! -e $Q/cem-replay/runs/transam-m06_p06-tp03/episodes.csv ]; then
  log "start cem replay"
  /usr/bin/time -v -o $Q/cem-replay.time-v.txt nice -n 19 $T run --phi 0.3 --sources $(src m06 p06) \
    --seeds 1 --threads 1 --out $Q/cem-replay/runs/transam-m06_p06-tp03 > $Q/cem-replay.log 2>&1
  log "end cem replay rc=$?"
fi
SETTINGS=""
for t in -0.9 -0.3 0.0 0.3 0.9; do SETTINGS="$SETTINGS m06_p06:$t"; done
for t in -0.9 -0.6 0.0 0.6 0.9; do SETTINGS="$SETTINGS m03_p03:$t"; done
for t in -0.9 0.0 0.3 0.6 0.9; do SETTINGS="$SETTINGS m06_m03:$t"; done
for t in -0.9 -0.6 -0.3 0.0 0.3 0.6 0.9; do SETTINGS="$SETTINGS none:$t"; done
key() { python3 -c "p=$1; print(('p' if p>=0 else 'm')+f'{abs(p):.1f}'.replace('.',''))"; }
for n in "$@"; do
  for st in $SETTINGS; do
    set_=${st%%:*}; t=${st#*:}
    if [ $set_ = none ]; then name=scratch-none-t$(key $t); args="--method scratch"
    else name=transam-$set_-t$(key $t); args="--sources $(src ${set_//_/ })"; fi
    for opt in icem mppi; do
      spec=$ICEM; [ $opt = mppi ] && spec=$MPPI
      start=$(date +%s.%N)
      log "start $opt $name seeds $n"
      /usr/bin/time -v -a -o $Q/$opt/time-v.txt nice -n 19 $T run --phi $t $args --seeds $n --threads 1 \
        --resume --optimizer $spec --out $Q/$opt/runs/$name >> $Q/$opt/run.log 2>&1
      rc=$?
      end=$(date +%s.%N)
      echo "$opt,$name,$n,$rc,$(python3 -c "print(f'{$end-$start:.1f}')")" >> $Q/walls.csv
      log "end $opt $name seeds $n rc=$rc"
    done
  done
done
log "done"
