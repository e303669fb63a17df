#!/usr/bin/env bash
# `transam ur5 jitter` at K = 4 UR5 sources, 20 particles (TS-inf), 2 threads, against the
# in-process emulator (φ = 0), budget "auto", 200 steps: one run per optimiser spec given.
# `ur5 jitter` plans on rayon's global pool, which has one thread per core; RAYON_NUM_THREADS=2
# pins the 2 threads whatever the machine. Appends each run's JSON line (or, when the auto
# budget refuses the planner, the refusal) to jitter.jsonl and `uptime` before and after to
# run.log, both beside this script.
#   SCRATCH=... BIN=bin/transam docs/results/ur5-jitter-k4/run.sh cem icem:population=90,iterations=5
set -uo pipefail
: "${SCRATCH:?set SCRATCH}"
BIN=${BIN:-target/release/transam}
HERE=$(dirname "$0")
S=$SCRATCH/ur5-k4
SOURCES=$S/src-plus10.safetensors,$S/src-minus10.safetensors,$S/src-plus5.safetensors,$S/src-minus5.safetensors
BUDGET=${BUDGET:-auto}
for spec in "$@"; do
  cmd=("$BIN" ur5 jitter --sources "$SOURCES" --method transam --particles 20 --propagation ts-inf
       --optimizer "$spec" --compute-budget-ms "$BUDGET" --steps 200)
  {
    echo "## $(date -u +%FT%TZ) RAYON_NUM_THREADS=2 ur5 jitter --optimizer $spec --compute-budget-ms $BUDGET"
    echo "before: $(uptime)"
  } >>"$HERE/run.log"
  out=$(RAYON_NUM_THREADS=2 "${cmd[@]}" 2>"$S/jitter.err")
  rc=$?
  {
    echo "after:  $(uptime)"
    echo "exit $rc"
    cat "$S/jitter.err"
  } >>"$HERE/run.log"
  if [ $rc -eq 0 ]; then
    echo "$out" >>"$HERE/jitter.jsonl"
  else
    python3 -c 'import json,sys; print(json.dumps({"optimizer": sys.argv[1], "budget": sys.argv[2], "refused": sys.argv[3].strip()}))' \
      "$spec" "$BUDGET" "$(cat "$S/jitter.err")" >>"$HERE/jitter.jsonl"
  fi
  echo "$spec: exit $rc"
done
