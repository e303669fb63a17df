#!/usr/bin/env bash
# Four UR5 source models for `transam ur5 jitter` at K = 4, made as docs/ur5.md "UR5 source
# models" made the K = 2 pair: per source an emulator on ephemeral ports at its φ and
# client/ur5/cell.example.toml with those ports, φ and log_path, then `source train --env ur5`
# (20 episodes, the first 2 random, Adam 0.01). The four sessions run side by side.
# φ = ±10° (the paper's, seeds 1 and 2 as before) and ±5° (seeds 3 and 4).
# Writes $SCRATCH/ur5-k4/src-*.safetensors; the models stay out of git.
#   SCRATCH=... BIN=bin/transam docs/results/ur5-jitter-k4/sources.sh
set -euo pipefail
: "${SCRATCH:?set SCRATCH}"
BIN=${BIN:-target/release/transam}
BIN=$(realpath "$BIN")
EXAMPLE=$(realpath client/ur5/cell.example.toml)
OUT=$SCRATCH/ur5-k4
mkdir -p "$OUT"
cd "$OUT"
pids=()
emus=()
trap 'kill "${emus[@]}" 2>/dev/null || true' EXIT
for entry in plus10:0.1745:1 minus10:-0.1745:2 plus5:0.0873:3 minus5:-0.0873:4; do
  IFS=: read -r name phi seed <<<"$entry"
  "$BIN" ur5-emulator --bind 127.0.0.1 --rtde-port 0 --secondary-port 0 --ft-port 0 \
    --phi "$phi" --seed "$seed" </dev/null >"$name.emu.json" 2>"$name.emu.log" &
  emus+=($!)
  for _ in $(seq 50); do [ -s "$name.emu.json" ] && break; sleep 0.1; done
  ports=$(head -1 "$name.emu.json")
  rtde=$(python3 -c 'import json,sys; print(json.loads(sys.argv[1])["rtde_port"])' "$ports")
  secondary=$(python3 -c 'import json,sys; print(json.loads(sys.argv[1])["secondary_port"])' "$ports")
  ft=$(python3 -c 'import json,sys; print(json.loads(sys.argv[1])["ft_port"])' "$ports")
  sed -e "s/^log_path = .*/log_path = \"$name-steps.jsonl\"/" \
      -e "s/^rtde_port = .*/rtde_port = $rtde/" \
      -e "s/^secondary_port = .*/secondary_port = $secondary/" \
      -e "0,/^port = .*/s//port = $ft/" \
      -e "s/^phi = .*/phi = $phi/" "$EXAMPLE" >"$name.toml"
  /usr/bin/time -v -o "$name.time-v.txt" "$BIN" source train --env ur5 --cell "$name.toml" \
    --cell-name "emu-$name" --seed "$seed" --out "src-$name.safetensors" \
    --episodes 20 --random-episodes 2 --lr 0.01 --resume >"$name.train.log" 2>&1 &
  pids+=($!)
done
status=0
for p in "${pids[@]}"; do wait "$p" || status=1; done
exit $status
