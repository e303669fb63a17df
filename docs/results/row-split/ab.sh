#!/bin/bash
# act() on two threads before and after splitting a member's rows into blocks across the
# pool (docs/performance.md, "A member's rows split across the cores"). BASE and NEW are
# `transam` binaries built from the commit before and with the change.
# Usage: BASE=... NEW=... bash ab.sh ROUNDS   (about 4 min at 7 rounds)
set -eu
R=${1:-7}
AB="python3 $(dirname "$0")/../../../client/planner/bench/act_ab.py --base $BASE --new $NEW --base-label base --new-label row-split --threads 2 --rounds $R --steps 5"
$AB --sources 0,2,4 --extra "--particles 20 --propagation ts-inf" > p20.txt
$AB --sources 0,2,4 --extra "--particles 5 --propagation ts-inf" > p5.txt
$AB --sources 0,4 > p1.txt
