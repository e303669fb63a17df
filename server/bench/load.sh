#!/usr/bin/env bash
# Load and memory benchmark of the registry on loopback (see docs/registry.md).
# 64 wrk connections for DURATION s (32 reading metadata, 32 downloading a ~1 MB model)
# while 8 curl clients upload distinct models; then checks for 5xx and verifies every
# uploaded blob against its sha256. Needs wrk and curl. Usage: server/bench/load.sh [DURATION]
# The server's environment applies (e.g. TRANSAM_BLOB_CACHE_BYTES=0 serves every download from disk).
DURATION=${1:-60}
source "$(dirname "$0")/lib.sh" bench_models
"$EXAMPLES/bench_models" "$WORK/models" 161 200   # ~1 MB each (hidden 200, 5 members)
TOKEN=$("$BIN" token create --scope admin --principal bench --data "$WORK/data")
# The load generator is one client with one token: the per-token rate limit (100/s by
# default) would refuse nearly all of it, so it is off here (TRANSAM_RATE_LIMIT_PER_SEC=0
# unless the caller set it); every other limit keeps its default.
serve TRANSAM_RATE_LIMIT_PER_SEC="${TRANSAM_RATE_LIMIT_PER_SEC:-0}"
DIGEST=$(upload "$WORK/models/model-0.safetensors" bench)
SIZE=$(stat -c %s "$WORK/models/model-0.safetensors")
sleep 1
rss() { awk '/VmRSS/ {print $2}' /proc/$SERVER/status; }
IDLE_RSS=$(rss)
# No `response` callback: with one, wrk copies every body into a Lua string, which on a
# 1 MB download costs the shared cores more than the server does (measured in
# docs/registry.md). wrk counts every status >= 400 in errors.status anyway, and the
# server log is searched for 5xx below.
cat > "$WORK/count.lua" <<'LUA'
done = function(summary, latency, requests)
  io.write(string.format("RESULT requests=%d duration_s=%.2f rps=%.1f bytes=%d p50_ms=%.2f p99_ms=%.2f non2xx_or_socket_errors=%d\n",
    summary.requests, summary.duration / 1e6, summary.requests / (summary.duration / 1e6), summary.bytes,
    latency:percentile(50) / 1000, latency:percentile(99) / 1000,
    summary.errors.status + summary.errors.connect + summary.errors.read + summary.errors.write + summary.errors.timeout))
end
LUA
# 8 uploaders, 20 distinct models each (files 1..160), in a loop until wrk ends.
UPLOADERS=()
for c in $(seq 0 7); do
  ( for i in $(seq 1 20); do upload_code "$WORK/models/model-$((c * 20 + i)).safetensors" bench; done > "$WORK/up-$c.codes" ) &
  UPLOADERS+=($!)
done
# Server CPU time (user + system, clock ticks) over the load window: a figure that, unlike
# throughput, does not depend much on what else shares the cores.
cpu() { awk '{print $14 + $15}' /proc/$SERVER/stat; }
LOAD_BEFORE=$(cut -d' ' -f1-3 /proc/loadavg)
CPU0=$(cpu)
wrk -t1 -c32 -d"${DURATION}s" --latency -s "$WORK/count.lua" -H "Authorization: Bearer $TOKEN" \
  "$BASE/api/v1/models/$DIGEST" > "$WORK/meta.txt" &
META=$!
wrk -t1 -c32 -d"${DURATION}s" --latency -s "$WORK/count.lua" -H "Authorization: Bearer $TOKEN" \
  "$BASE/api/v1/models/$DIGEST/download" > "$WORK/dl.txt" &
DL=$!
PEAK=0
while kill -0 $META 2>/dev/null; do r=$(rss); [ "$r" -gt "$PEAK" ] && PEAK=$r; sleep 1; done
wait $META $DL
CPU1=$(cpu)
wait "${UPLOADERS[@]}"   # not a bare `wait`: that would wait for the server too
echo "model size: $SIZE bytes"
echo "metadata GET:  $(grep RESULT "$WORK/meta.txt")"
echo "download:      $(grep RESULT "$WORK/dl.txt")"
awk -v l="$(grep RESULT "$WORK/dl.txt")" 'BEGIN { split(l, a, " "); for (i in a) { split(a[i], kv, "="); v[kv[1]] = kv[2] }
  printf "download MB/s: %.1f\n", v["bytes"] / v["duration_s"] / 1e6 }'
echo "uploads: $(cat "$WORK"/up-*.codes | sort | uniq -c | tr '\n' ' ')"
echo "idle RSS: $((IDLE_RSS / 1024)) MiB; peak RSS under load: $((PEAK / 1024)) MiB"
awk -v t="$((CPU1 - CPU0))" -v hz="$(getconf CLK_TCK)" -v d="$DURATION" \
  'BEGIN { printf "server CPU during the load: %.1f s (%.0f%% of 2 cores)\n", t / hz, 100 * t / hz / d / 2 }'
echo "load average before the load: $LOAD_BEFORE; after: $(cut -d' ' -f1-3 /proc/loadavg)"
grep -c ' 5[0-9][0-9] ' "$WORK/serve.err" || true
# Every uploaded model is intact: download and compare sha256.
BADBLOB=0
for i in $(seq 0 160); do
  d=$(sha256sum "$WORK/models/model-$i.safetensors" | cut -d' ' -f1)
  got=$(curl -sS -H "Authorization: Bearer $TOKEN" "$BASE/api/v1/models/$d/download" | sha256sum | cut -d' ' -f1)
  [ "$d" = "$got" ] || { echo "blob $i ($d) corrupt or missing"; BADBLOB=$((BADBLOB + 1)); }
done
echo "blobs verified: $((161 - BADBLOB))/161 intact"
