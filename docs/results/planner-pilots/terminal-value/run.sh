#!/bin/bash
# Terms beyond the planner's horizon (session 19; README.md, "A learned term beyond the
# horizon"). T: the transam binary of the revision named per run; S as in the other pilots.
# About 3 min per line, two at a time on 2 cores.
set -eu
T=${T:-transam}; S=${S:?set S to the sources/ directory of a Table I run: transam experiment table1 --out DIR writes DIR/sources}; SRC=$S/sim-m06.safetensors,$S/sim-p06.safetensors
run() { out=$1; shift; $T run --phi 0.3 --seeds 4 --threads 1 "$@" --out $out > $out.log 2>&1; }
# Revision 357edf9 (--terminal-value: the Monte Carlo return per step left, clamped to the
# targets' range); return-w1-unclamped is the same without the clamp (its diff: the
# `range` field of models/src/value.rs).
run return-w1 --sources $SRC --terminal-value 1 &
run return-w0.3 --sources $SRC --terminal-value 0.3; wait
# Revision b1c2994 and later (--stop-risk: the risk of a safety stop within 5 steps).
run stop-risk-w1 --sources $SRC --stop-risk 1 &
run stop-risk-w3 --sources $SRC --stop-risk 3; wait
run stop-risk-w0.3 --sources $SRC --stop-risk 0.3 &
run scratch-stop-risk-w1 --method scratch --stop-risk 1; wait
# b1c2994 with residual-value.patch applied: --stop-risk W then charges
# W · left · (r(s_H) + δ(s_H)), δ fitted to the return per step left less the state's reward.
TRANSAM_RESIDUAL_VALUE=1 run residual-w1 --sources $SRC --stop-risk 1 &
TRANSAM_RESIDUAL_VALUE=1 run residual-w0.3 --sources $SRC --stop-risk 0.3; wait
