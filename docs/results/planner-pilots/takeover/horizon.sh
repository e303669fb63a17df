#!/bin/bash
# The oracle takes over with a longer horizon than the learned planner's 3 (session 18;
# docs/results/planner-pilots/README.md, "A longer horizon repairs the entry").
# S as in run.sh. About 5-8 min per command on 2 cores.
set -eu
S=${S:?set S to the sources/ directory of a Table I run: transam experiment table1 --out DIR writes DIR/sources}
T="--phi 0.3 --sources $S/sim-m06.safetensors,$S/sim-p06.safetensors --seeds 4"
cargo run --release -p transam --example oracle_takeover -- $T --oracle-horizon 5 --at entry > transam-h5-entry.txt
cargo run --release -p transam --example oracle_takeover -- $T --oracle-horizon 8 --at entry > transam-h8-entry.txt
cargo run --release -p transam --example oracle_takeover -- $T --oracle-horizon 8 --at jam > transam-h8-jam.txt
cargo run --release -p transam --example oracle_takeover -- --phi 0.3 --seeds 4 --oracle-horizon 8 --at entry > scratch-h8-entry.txt
