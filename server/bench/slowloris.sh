#!/usr/bin/env bash
# Slowloris benchmark of the registry on loopback (see docs/registry.md, "Limits").
# In each round, three cells of SECONDS s, one after the other on a fresh server each:
#   quiet   — 64 wrk connections GET one model's metadata, nothing else;
#   off     — the same while 500 slowloris connections each send an endless request head
#             one byte a second (server/examples/slowloris.rs), every limit off
#             (what the server did before the limits: axum::serve set no header timer);
#   on      — the same attack against the default limits (header timeout 20 s, …).
# The rate limit is off in all three: wrk is one client with one token, whose thousands
# of requests a second the per-token limit would refuse by design (tests cover it).
# Reports per cell wrk's requests/s, p50/p99/max latency and errors, the attackers'
# counts, and the server's open file descriptors and RSS at the end of the cell.
# Needs wrk and curl. Usage: server/bench/slowloris.sh [SECONDS] [ROUNDS] [SLOW_CONNECTIONS]
SECONDS_PER_CELL=${1:-30}
ROUNDS=${2:-3}
SLOW=${3:-500}
source "$(dirname "$0")/lib.sh" bench_models slowloris
"$EXAMPLES/bench_models" "$WORK/models" 1 200 > /dev/null
TOKEN=$("$BIN" token create --scope admin --principal bench --data "$WORK/data" 2> /dev/null)
cat > "$WORK/report.lua" <<'LUA'
done = function(summary, latency, requests)
  io.write(string.format("RESULT rps=%.1f p50_ms=%.2f p99_ms=%.2f max_ms=%.2f errors_connect=%d errors_read=%d errors_write=%d errors_timeout=%d non2xx=%d\n",
    summary.requests / (summary.duration / 1e6), latency:percentile(50) / 1000, latency:percentile(99) / 1000,
    latency.max / 1000, summary.errors.connect, summary.errors.read, summary.errors.write,
    summary.errors.timeout, summary.errors.status))
end
LUA

start_server() {
  if [ "$1" = on ]; then
    serve TRANSAM_RATE_LIMIT_PER_SEC=0
  else
    serve TRANSAM_RATE_LIMIT_PER_SEC=0 TRANSAM_HEADER_TIMEOUT_SECS=0 TRANSAM_BODY_IDLE_TIMEOUT_SECS=0 \
      TRANSAM_BODY_TIMEOUT_SECS=0 TRANSAM_MAX_CONCURRENT_UPLOADS=0
  fi
}

# One cell: $1 = quiet | off | on.
cell() {
  local mode=$1 limits=off slow_pid=
  [ "$mode" = on ] && limits=on
  start_server $limits
  DIGEST=$(curl -sS -H "Authorization: Bearer $TOKEN" -H 'Content-Type: application/octet-stream' \
    --data-binary "@$WORK/models/model-0.safetensors" "$BASE/api/v1/models?cell=bench" \
    | sed 's/.*"digest":"\([0-9a-f]*\)".*/\1/')
  if [ "$mode" != quiet ]; then
    # The attack starts 3 s before the clients and runs until after they stop.
    "$EXAMPLES/slowloris" "$ADDR" "$SLOW" $((SECONDS_PER_CELL + 5)) 1000 > "$WORK/slow.txt" &
    slow_pid=$!
    sleep 3
  fi
  local fds_before
  fds_before=$(ls /proc/$SERVER/fd | wc -l)
  wrk -t2 -c64 -d"${SECONDS_PER_CELL}s" --latency -s "$WORK/report.lua" \
    -H "Authorization: Bearer $TOKEN" "$BASE/api/v1/models/$DIGEST" > "$WORK/wrk.txt"
  local fds_after rss
  fds_after=$(ls /proc/$SERVER/fd | wc -l)
  rss=$(awk '/VmRSS/ {print int($2 / 1024)}' /proc/$SERVER/status)
  local slow_line="-"
  if [ -n "$slow_pid" ]; then
    wait $slow_pid
    slow_line=$(grep SLOW "$WORK/slow.txt" | sed 's/^SLOW //')
  fi
  printf '%-5s limits=%-3s %s server_fds_start=%s server_fds_end=%s rss_mib=%s\n' \
    "$mode" "$limits" "$(grep RESULT "$WORK/wrk.txt" | sed 's/^RESULT //')" "$fds_before" "$fds_after" "$rss"
  [ "$slow_line" = "-" ] || printf '      attackers: %s\n' "$slow_line"
  stop_server
}

echo "slowloris.sh: ${SECONDS_PER_CELL} s per cell, $ROUNDS rounds, $SLOW slow connections, 64 wrk connections (2 threads), revision $(git rev-parse --short HEAD)"
echo "load average before: $(cut -d' ' -f1-3 /proc/loadavg); nproc $(nproc)"
for r in $(seq 1 "$ROUNDS"); do
  echo "round $r"
  # Alternate the order so that drift of the shared machine hits both sides.
  if [ $((r % 2)) -eq 1 ]; then order="quiet off on"; else order="on off quiet"; fi
  for mode in $order; do cell "$mode"; done
done
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
