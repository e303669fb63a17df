#!/bin/bash
# A penalty on changing the action (session 19; README.md, "Smoother commands").
# T: the transam binary; S as in the other pilots. About 3 min per line, two at a time.
set -eu
T=${T:-transam}; S=${S:?set S to the sources/ directory of a Table I run: transam experiment table1 --out DIR writes DIR/sources}; SRC=$S/sim-m06.safetensors,$S/sim-p06.safetensors
run() { out=$1; shift; $T run --phi 0.3 --seeds 4 --threads 1 "$@" --out $out > $out.log 2>&1; }
run w0.2 --sources $SRC --smoothness 0.2 &
run w0.5 --sources $SRC --smoothness 0.5; wait
run w1 --sources $SRC --smoothness 1 &
run w5 --sources $SRC --smoothness 5; wait
