#!/usr/bin/env bash
# A/B of the registry against a base revision (see docs/registry.md, "Read path A/B"):
# builds BASE in a temporary git worktree with its own target directory, then runs base
# ("old") and the working tree ("new") in alternating rounds — old first in odd rounds, new
# first in even ones — each on a fresh data directory under the same load:
#   upload   8 curl clients upload 160 distinct ~1 MB models at once (as load.sh does);
#   get      wrk -t2 -c64 on GET /api/v1/models/{digest} for DURATION s;
#   list     wrk -t2 -c64 on GET /api/v1/models (the first page: 50 of the 161 models).
# Prints per round each side's requests/s (uploads/s for upload) and the server's CPU time
# per request (user + system from /proc: the figure that depends least on what else shares
# the cores), the new/old ratios, and their medians over the rounds. Any status other than
# the expected one (201 for uploads, 2xx for wrk) aborts the run. Needs git, wrk and curl.
#
# Usage: server/bench/ab.sh [BASE [ROUNDS [DURATION]]]
#   BASE      a revision; default: the newest release tag (v*) that is an ancestor of
#             HEAD~1, else HEAD~1 (the previous revision of the branch).
#   ROUNDS    default 3;  DURATION  seconds per wrk run, default 10.
# AB_BASE_TARGET_DIR: the base's target directory (default: a temporary one, seeded with
# a copy of this tree's release build so that unchanged dependencies are not recompiled).
# AB_BASE_SRC: an existing checkout of BASE to build in (default: a temporary worktree).
# Give both, kept between runs, to rebuild nothing of the base (cargo recompiles the
# workspace's own crates when their path changes).
# The rate limit is off in both (TRANSAM_RATE_LIMIT_PER_SEC=0: one client, one token;
# revisions before the limits ignore the variable); every other setting is the default.
ROUNDS=${2:-3}
DURATION=${3:-10}
source "$(dirname "$0")/lib.sh" bench_models
NEW_BIN=$(realpath "$BIN")

if [ -n "${1:-}" ]; then
  BASE_REV=$1
else
  BASE_REV=$(git describe --tags --abbrev=0 --match 'v*' HEAD~1 2> /dev/null || echo HEAD~1)
fi
BASE_SHA=$(git rev-parse --verify "$BASE_REV^{commit}")
BASE_TARGET=$(realpath -m "${AB_BASE_TARGET_DIR:-$WORK/base-target}")
if [ -n "${AB_BASE_SRC:-}" ]; then
  BASE_SRC=$(realpath "$AB_BASE_SRC")
  [ "$(git -C "$BASE_SRC" rev-parse HEAD)" = "$BASE_SHA" ] || { echo "AB_BASE_SRC is not at $BASE_SHA"; exit 1; }
else
  BASE_SRC=$WORK/base-src
  remove_base_tree() { git worktree remove --force "$BASE_SRC" 2> /dev/null || true; }
  trap 'remove_base_tree; cleanup' EXIT
  git worktree add --detach -q "$BASE_SRC" "$BASE_SHA"
fi
if [ ! -d "$BASE_TARGET/release" ]; then
  mkdir -p "$BASE_TARGET"
  cp -a --reflink=auto "$TARGET/release" "$BASE_TARGET/"
fi
echo "building the base $BASE_REV ($BASE_SHA) in $BASE_TARGET"
(cd "$BASE_SRC" && CARGO_TARGET_DIR=$BASE_TARGET cargo build --release -q -p transam-registry --bin transam-registry)
OLD_BIN=$BASE_TARGET/release/transam-registry

"$EXAMPLES/bench_models" "$WORK/models" 161 200   # ~1 MB each (hidden 200, 5 members)
DIGEST=$(sha256sum "$WORK/models/model-0.safetensors" | cut -d' ' -f1)
cat > "$WORK/rps.lua" <<'LUA'
done = function(summary, latency, requests)
  io.write(string.format("RESULT requests=%d rps=%.1f errors=%d\n",
    summary.requests, summary.requests / (summary.duration / 1e6),
    summary.errors.status + summary.errors.connect + summary.errors.read + summary.errors.write + summary.errors.timeout))
end
LUA
cpu() { awk '{print $14 + $15}' "/proc/$SERVER/stat"; }
HZ=$(getconf CLK_TCK)
# per_request REQUESTS TICKS: server CPU microseconds per request.
per_request() { awk -v n="$1" -v t="$2" -v hz="$HZ" 'BEGIN { printf "%.1f", 1e6 * t / hz / n }'; }

# wrk_rps PATH: wrk -t2 -c64 on PATH; sets RPS and US (server CPU µs per request).
wrk_rps() {
  local c0 line requests
  c0=$(cpu)
  line=$(wrk -t2 -c64 -d"${DURATION}s" -s "$WORK/rps.lua" -H "Authorization: Bearer $TOKEN" \
    "$BASE$1" | grep '^RESULT')
  US=$(per_request "$(sed 's/.*requests=\([0-9]*\).*/\1/' <<< "$line")" "$(($(cpu) - c0))")
  RPS=$(sed 's/.*rps=\([0-9.]*\).*/\1/' <<< "$line")
  [ "$(sed 's/.*errors=//' <<< "$line")" = 0 ] || { echo "errors on $1: $line"; exit 1; }
}

# measure SIDE BIN: one round of one side on a fresh data directory; appends
# "SIDE upload|get|list RATE CPU_US" lines to $WORK/results.
measure() {
  local side=$1 t0 t1 c0 codes
  BIN=$2
  rm -rf "$WORK/data"
  # Revisions before token principals take --name only; later ones need --principal.
  TOKEN=$("$BIN" token create --scope admin --principal ab --data "$WORK/data" 2> /dev/null ||
    "$BIN" token create --scope admin --name ab --data "$WORK/data" 2> /dev/null)
  serve TRANSAM_RATE_LIMIT_PER_SEC=0
  c0=$(cpu)
  t0=$(date +%s.%N)
  local uploaders=()
  for c in $(seq 0 7); do
    ( for i in $(seq 1 20); do upload_code "$WORK/models/model-$((c * 20 + i)).safetensors" ab; done \
        > "$WORK/up-$c.codes" ) &
    uploaders+=($!)
  done
  wait "${uploaders[@]}"   # not a bare `wait`: that would wait for the server too
  t1=$(date +%s.%N)
  codes=$(cat "$WORK"/up-*.codes | sort | uniq -c | tr -s ' \n' ' ')
  [ "$codes" = " 160 201 " ] || { echo "$side uploads answered: $codes"; exit 1; }
  echo "$side upload $(awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.1f", 160 / (b - a) }') \
$(per_request 160 "$(($(cpu) - c0))")" >> "$WORK/results"
  [ "$(upload "$WORK/models/model-0.safetensors" ab)" = "$DIGEST" ] || { echo "$side: no digest"; exit 1; }
  wrk_rps "/api/v1/models/$DIGEST"
  echo "$side get $RPS $US" >> "$WORK/results"
  wrk_rps "/api/v1/models"
  echo "$side list $RPS $US" >> "$WORK/results"
  stop_server
}

echo "base (old): $BASE_REV = $BASE_SHA; new: $(git rev-parse HEAD)$(git diff --quiet HEAD -- server || echo ' + uncommitted changes')"
echo "load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
for r in $(seq 1 "$ROUNDS"); do
  : > "$WORK/results"
  if [ $((r % 2)) = 1 ]; then measure old "$OLD_BIN"; measure new "$NEW_BIN"
  else measure new "$NEW_BIN"; measure old "$OLD_BIN"; fi
  for what in upload get list; do
    awk -v r="$r" -v w="$what" '$2 == w { rate[$1] = $3; us[$1] = $4 }
      END { printf "round %d %-6s old %9.1f/s %7.1f us/req | new %9.1f/s %7.1f us/req | new/old rate %.3f cpu %.3f\n",
        r, w, rate["old"], us["old"], rate["new"], us["new"], rate["new"] / rate["old"], us["new"] / us["old"] }' \
      "$WORK/results"
  done | tee -a "$WORK/rounds"
done
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
# Medians over the rounds of the new/old ratios (rate: > 1 is faster; CPU per request:
# < 1 is cheaper). A round's line ends "rate R cpu C".
median() { sort -g | awk '{ v[NR] = $1 } END { print (NR % 2) ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2 }'; }
for what in upload get list; do
  echo "median new/old $what: rate $(awk -v w="$what" '$3 == w { print $(NF - 2) }' "$WORK/rounds" | median)," \
    "cpu per request $(awk -v w="$what" '$3 == w { print $NF }' "$WORK/rounds" | median) ($ROUNDS rounds)"
done
