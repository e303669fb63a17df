#!/bin/bash
# Whole sessions, the planner before and after leaving ended rollouts out of its predictions
# (issue 17, session 17): BASE and NEW run the same session side by side, one per core, the
# same minute, and swap cores every round. Prints wall seconds per run and checks that both
# wrote the same episodes.csv. Usage: BASE=... NEW=... S=SOURCES_DIR bash ab.sh ROUNDS OUT
set -eu
rounds=${1:-3}; out=${2:-/tmp/live-rows-ab}; mkdir -p "$out"
settings=(
  "k2-tp03|--phi 0.3 --sources $S/sim-m06.safetensors,$S/sim-p06.safetensors"
  "k4-tp09|--phi 0.9 --sources $S/sim-m06.safetensors,$S/sim-m03.safetensors,$S/sim-p03.safetensors,$S/sim-p06.safetensors"
  "scratch-tp03|--phi 0.3 --method scratch"
)
one() { # binary cpu dir args...
  local bin=$1 cpu=$2 dir=$3; shift 3
  /usr/bin/time -f %e -o "$dir.time" taskset -c "$cpu" "$bin" run --seeds 2 --threads 1 "$@" --out "$dir" > "$dir.log" 2>&1
}
echo "round setting base_s new_s new/base identical"
for r in $(seq 0 $((rounds - 1))); do
  for s in "${settings[@]}"; do
    name=${s%%|*}; args=${s#*|}
    b=$out/$name-base-$r; n=$out/$name-new-$r; rm -rf "$b" "$n"
    if [ $((r % 2)) -eq 0 ]; then cb=0; cn=1; else cb=1; cn=0; fi
    one "$BASE" $cb "$b" $args & one "$NEW" $cn "$n" $args; wait
    same=$(cmp -s "$b/episodes.csv" "$n/episodes.csv" && echo yes || echo NO)
    tb=$(cat "$b.time"); tn=$(cat "$n.time")
    echo "$r $name $tb $tn $(python3 -c "print(f'{$tn/$tb:.3f}')") $same"
  done
done
