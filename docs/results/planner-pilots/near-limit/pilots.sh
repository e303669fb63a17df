#!/bin/bash
# The near-limit pilots of session 16 (docs/results/planner-pilots/README.md, "The error near the limits").
T=${T:-transam}; S=${S:?set S to the sources/ directory of a Table I run: transam experiment table1 --out DIR writes DIR/sources}; SRC=$S/sim-m06.safetensors,$S/sim-p06.safetensors
run() { out=$1; shift; $T run --phi 0.3 --seeds 4 --threads 1 "$@" --out $out > $out.log 2>&1; }
run transam --sources $SRC &
run mean-agg --sources $SRC --method mean-agg; wait
run no-aux --sources $SRC --method no-aux &
run scratch --method scratch; wait
run w3 --sources $SRC --near-limit-weight 3 &
run w10 --sources $SRC --near-limit-weight 10; wait
run h1 --sources $SRC --horizon 1 &
run h2 --sources $SRC --horizon 2; wait
run h5 --sources $SRC --horizon 5 &
run h5-b0.02 --sources $SRC --horizon 5 --safety-barrier 0.02; wait
run b0.005 --sources $SRC --safety-barrier 0.005 &
run b0.01 --sources $SRC --safety-barrier 0.01; wait
# Session 18 (README.md, "A longer horizon repairs the entry"): the learned planner at horizon 8.
run h8 --sources $SRC --horizon 8
