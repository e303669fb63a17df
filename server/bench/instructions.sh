#!/usr/bin/env bash
# Instructions per request of GET /api/v1/models/{digest} (see docs/registry.md, "Read
# path A/B"): a figure that, unlike requests/s or CPU time, does not depend on what else
# shares the cores. Runs each given server binary under `valgrind --tool=callgrind` on a
# fresh data directory with one uploaded model, sends WARMUP GETs (connections, caches,
# prepared statements), zeroes the counters, sends REQUESTS GETs over one keep-alive
# connection (curl), dumps the counters and prints the instructions (Ir) per request of
# the whole server process. The callgrind file is kept ($KEEP/NAME.callgrind, default
# $WORK, removed on exit) for `callgrind_annotate --inclusive=yes`. Needs valgrind, curl.
#
# Usage: server/bench/instructions.sh [BIN...]    (default: this tree's release build)
#   REQUESTS (default 2000), WARMUP (default 200), ROUTE (default the model's metadata:
#   /api/v1/models/DIGEST; `list` for GET /api/v1/models), KEEP (a directory to keep the
#   callgrind files in).
# The rate limit is off (TRANSAM_RATE_LIMIT_PER_SEC=0), as in ab.sh.
REQUESTS=${REQUESTS:-2000}
WARMUP=${WARMUP:-200}
source "$(dirname "$0")/lib.sh" bench_models
[ $# -gt 0 ] || set -- "$BIN"
KEEP=${KEEP:-$WORK}
mkdir -p "$KEEP"
"$EXAMPLES/bench_models" "$WORK/models" 1 200

# get_n N: N GETs of $ROUTE_PATH over one connection; fails unless every status is 200.
get_n() {
  local n=$1 config=$WORK/curl.config
  {
    echo "header = \"Authorization: Bearer $TOKEN\""
    for _ in $(seq 1 "$n"); do echo "url = \"$BASE$ROUTE_PATH\""; echo 'output = "/dev/null"'; done
  } > "$config"
  local codes
  codes=$(curl -sS -K "$config" -w '%{http_code}\n' | sort | uniq -c | tr -s ' \n' ' ')
  [ "$codes" = " $n 200 " ] || { echo "GET $ROUTE_PATH answered: $codes"; exit 1; }
}

for bin in "$@"; do
  real=$(realpath "$bin")
  name=$(basename "$(dirname "$(dirname "$real")")")-$(basename "$real")
  out=$KEEP/$name.callgrind
  rm -rf "$WORK/data"
  # Revisions before token principals take --name only; later ones need --principal.
  TOKEN=$("$real" token create --scope admin --principal ab --data "$WORK/data" 2> /dev/null ||
    "$real" token create --scope admin --name ab --data "$WORK/data" 2> /dev/null)
  cat > "$WORK/under-callgrind" <<SH
#!/bin/sh
exec valgrind --tool=callgrind --callgrind-out-file=$out "$real" "\$@"
SH
  chmod +x "$WORK/under-callgrind"
  BIN=$WORK/under-callgrind
  serve TRANSAM_RATE_LIMIT_PER_SEC=0
  digest=$(upload "$WORK/models/model-0.safetensors" ab)
  [ "${ROUTE:-}" = list ] && ROUTE_PATH=/api/v1/models || ROUTE_PATH=/api/v1/models/$digest
  get_n "$WARMUP"
  # The server's pid is valgrind's (exec).
  callgrind_control -z "$SERVER" > /dev/null
  get_n "$REQUESTS"
  callgrind_control -d "$SERVER" > /dev/null
  stop_server
  # The dump after -z is the highest-numbered part file.
  part=$(ls "$out".* 2> /dev/null | sort -t. -k3 -n | tail -1)
  ir=$(grep -m1 '^summary:' "$part" | awk '{print $2}')
  echo "$name $bin: $(awk -v ir="$ir" -v n="$REQUESTS" 'BEGIN { printf "%.0f", ir / n }') instructions per GET $ROUTE_PATH ($REQUESTS requests; $part)"
done
