#!/bin/bash
# The oracle planner takes over the learned planner's stopped episodes (session 17;
# docs/results/planner-pilots/README.md, "Can the exact planner repair the entry?").
# S: the Table I run's source files (table1-10seeds-barrier/sources.txt lists them; the same
# weights come from `transam experiment table1 --seeds 1 --out DIR`, DIR/sources).
# About 12 min per command on 2 cores.
set -eu
S=${S:?set S to the sources/ directory of a Table I run: transam experiment table1 --out DIR writes DIR/sources}
cargo run --release -p transam --example oracle_takeover -- --phi 0.3 \
    --sources $S/sim-m06.safetensors,$S/sim-p06.safetensors --seeds 4 > transam.txt
cargo run --release -p transam --example oracle_takeover -- --phi 0.3 --seeds 4 > scratch.txt
