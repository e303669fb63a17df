#!/usr/bin/env bash
# Download-only A/B of the registry (see docs/registry.md, "Downloads"): for the blob cache
# off (TRANSAM_BLOB_CACHE_BYTES=0) and on (the default bound), 32 wrk connections download
# one ~1 MB model for DURATION s, once with a wrk `response` callback (wrk then copies every
# body into a Lua string, as the first load script did) and once without. Prints MB/s and
# the server's CPU time per download (user + system, from /proc), the figure that least
# depends on what else shares the cores. Needs wrk and curl.
# Usage: server/bench/download_ab.sh [DURATION]
set -euo pipefail
cd "$(dirname "$0")/../.."
DURATION=${1:-10}
TARGET=${CARGO_TARGET_DIR:-target}
cargo build --release -q -p transam-registry --bin transam-registry --example bench_models
BIN=$TARGET/release/transam-registry
WORK=$(mktemp -d)
SERVER=
trap '[ -n "$SERVER" ] && kill $SERVER 2>/dev/null; rm -rf "$WORK"' EXIT
"$TARGET/release/examples/bench_models" "$WORK/models" 1 200 > /dev/null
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
  rm -rf "$WORK/data" "$WORK/serve.out"   # no stale "listening" line from the last server
  TOKEN=$("$BIN" token create --scope admin --name ab --data "$WORK/data" 2> /dev/null)
  if [ "$cache" = 0 ]; then export TRANSAM_BLOB_CACHE_BYTES=0; else unset TRANSAM_BLOB_CACHE_BYTES; fi
  # One client, one token: the per-token rate limit would refuse it (see load.sh).
  TRANSAM_RATE_LIMIT_PER_SEC=0 "$BIN" serve --data "$WORK/data" --bind 127.0.0.1:0 > "$WORK/serve.out" 2> /dev/null &
  SERVER=$!
  until grep -qs listening "$WORK/serve.out"; do kill -0 $SERVER || exit 1; sleep 0.1; done
  BASE=$(sed -n 's/^listening on //p' "$WORK/serve.out")
  DIGEST=$(curl -sS -H "Authorization: Bearer $TOKEN" -H 'Content-Type: application/octet-stream' \
    --data-binary "@$WORK/models/model-0.safetensors" "$BASE/api/v1/models?cell=ab" | sed 's/.*"digest":"\([0-9a-f]*\)".*/\1/')
  for script in callback done; do
    c0=$(cpu)
    line=$(wrk -t1 -c32 -d"${DURATION}s" -s "$WORK/$script.lua" -H "Authorization: Bearer $TOKEN" \
      "$BASE/api/v1/models/$DIGEST/download" | grep '^requests=')
    c1=$(cpu)
    n=$(sed 's/^requests=\([0-9]*\).*/\1/' <<< "$line")
    awk -v c="$cache" -v s="$script" -v l="$line" -v t="$((c1 - c0))" -v hz="$HZ" -v n="$n" \
      'BEGIN { printf "cache=%-7s wrk=%-8s %s server_cpu_ms_per_download=%.3f\n", c, s, l, 1000 * t / hz / n }'
  done
  kill $SERVER; wait $SERVER 2> /dev/null || true
  SERVER=
done
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
