#!/usr/bin/env bash
# Download-only A/B of the registry (see docs/registry.md, "Downloads"): for the blob cache
# off (TRANSAM_BLOB_CACHE_BYTES=0) and on (the default bound), 32 wrk connections download
# one ~1 MB model for DURATION s, once with a wrk `response` callback (wrk then copies every
# body into a Lua string, as the first load script did) and once without. Prints MB/s and
# the server's CPU time per download (user + system, from /proc), the figure that least
# depends on what else shares the cores. Needs wrk and curl.
# Usage: server/bench/download_ab.sh [DURATION]
DURATION=${1:-10}
source "$(dirname "$0")/lib.sh" bench_models
"$EXAMPLES/bench_models" "$WORK/models" 1 200 > /dev/null
cat > "$WORK/done.lua" <<'LUA'
done = function(summary, latency, requests)
  io.write(string.format("requests=%d MB/s=%.1f p99_ms=%.2f errors=%d\n", summary.requests,
    summary.bytes / (summary.duration / 1e6) / 1e6, latency:percentile(99) / 1000,
    summary.errors.status + summary.errors.connect + summary.errors.read + summary.errors.write + summary.errors.timeout))
end
LUA
{ echo 'response = function(status, headers, body) end'; cat "$WORK/done.lua"; } > "$WORK/callback.lua"
cpu() { awk '{print $14 + $15}' "/proc/$SERVER/stat"; }
HZ=$(getconf CLK_TCK)
echo "load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
for cache in 0 default; do
  rm -rf "$WORK/data"
  TOKEN=$("$BIN" token create --scope admin --principal ab --data "$WORK/data" 2> /dev/null)
  if [ "$cache" = 0 ]; then export TRANSAM_BLOB_CACHE_BYTES=0; else unset TRANSAM_BLOB_CACHE_BYTES; fi
  # One client, one token: the per-token rate limit would refuse it (see load.sh).
  serve TRANSAM_RATE_LIMIT_PER_SEC=0
  DIGEST=$(upload "$WORK/models/model-0.safetensors" ab)
  for script in callback done; do
    c0=$(cpu)
    line=$(wrk -t1 -c32 -d"${DURATION}s" -s "$WORK/$script.lua" -H "Authorization: Bearer $TOKEN" \
      "$BASE/api/v1/models/$DIGEST/download" | grep '^requests=')
    c1=$(cpu)
    n=$(sed 's/^requests=\([0-9]*\).*/\1/' <<< "$line")
    awk -v c="$cache" -v s="$script" -v l="$line" -v t="$((c1 - c0))" -v hz="$HZ" -v n="$n" \
      'BEGIN { printf "cache=%-7s wrk=%-8s %s server_cpu_ms_per_download=%.3f\n", c, s, l, 1000 * t / hz / n }'
  done
  stop_server
done
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
