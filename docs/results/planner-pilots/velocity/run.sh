#!/bin/bash
# What the positions-only state leaves out, and the reward's alignment weight (session 18;
# docs/results/planner-pilots/README.md, "Is it the state, or the reward's alignment term?").
# S: the Table I run's source files (the same weights come from
# `transam experiment table1 --seeds 1 --out DIR`, DIR/sources).
# About 2 min for each velocity_information command and 1 min per weight on 2 cores.
set -eu
S=${S:?set S to the sources/ directory of a Table I run: transam experiment table1 --out DIR writes DIR/sources}
cargo run --release -p transam --example velocity_information -- --phi 0.3 \
    --sources $S/sim-m06.safetensors,$S/sim-p06.safetensors --seeds 4 > transam.txt
cargo run --release -p transam --example velocity_information -- --phi 0.3 --seeds 4 > scratch.txt
cargo run --release -p transam --example alignment_shaping -- --phi 0.3 \
    --sources $S/sim-m06.safetensors,$S/sim-p06.safetensors --seeds 4 \
    --weights 0,0.5,1,2,3 > alignment.txt
