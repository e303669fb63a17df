#!/usr/bin/env bash
# The scale-out registry against the embedded default, side by side on this machine
# (docs/registry.md, "Operating several replicas"). Each round runs both, in alternating
# order: (a) one `serve` process on SQLite + file blobs; (b) two replicas sharing a
# PostgreSQL database (Debian's server, a throw-away cluster) and an S3 bucket (moto's
# server mode, as in the tests). Under the same load — 32 connections reading metadata
# and 32 downloading a ~1 MB model for DURATION s, spread evenly over the replicas, while
# 8 clients upload 40 distinct ~1 MB models — it prints metadata GET/s, download MB/s and
# upload MB/s, then the per-round ratios (b)/(a) and their medians. Everything (servers,
# PostgreSQL, moto, wrk, curl) shares this machine's cores.
# Needs wrk, curl, PostgreSQL (apt-get install postgresql) and moto (pip install 'moto[server]').
# Usage: server/bench/load_scale.sh [ROUNDS] [DURATION]
ROUNDS=${1:-3}
DURATION=${2:-20}
source "$(dirname "$0")/lib.sh" bench_models
"$EXAMPLES/bench_models" "$WORK/models" 41 200   # ~1 MB each (hidden 200, 5 members)
SIZE=$(stat -c %s "$WORK/models/model-0.safetensors")
PIDS=()
trap 'kill "${PIDS[@]}" 2>/dev/null; [ -n "${PGDIR:-}" ] && rm -rf "$PGDIR"; rm -rf "$WORK"' EXIT

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }

# PostgreSQL: a throw-away cluster, run as nobody (initdb refuses root), on a free port.
PGBIN=$(ls -d /usr/lib/postgresql/*/bin | sort -V | tail -1)
PGDIR=$(mktemp -d /tmp/transam-pg.XXXXXX); chown nobody "$PGDIR"; chmod 700 "$PGDIR"
PGPORT=$(free_port)
runuser -u nobody -- "$PGBIN/initdb" -D "$PGDIR/data" -U transam --auth=trust -E UTF8 >/dev/null
runuser -u nobody -- "$PGBIN/postgres" -D "$PGDIR/data" -p "$PGPORT" -k "$PGDIR" \
  -c listen_addresses=127.0.0.1 -c fsync=on > "$PGDIR/log" 2>&1 &
PIDS+=($!)
until "$PGBIN/pg_isready" -q -h 127.0.0.1 -p "$PGPORT"; do sleep 0.2; done

# moto's S3 server on a free port.
S3PORT=$(free_port)
python3 -m moto.server -H 127.0.0.1 -p "$S3PORT" > "$WORK/moto.log" 2>&1 &
PIDS+=($!)
until curl -fs -o /dev/null "http://127.0.0.1:$S3PORT/moto-api/"; do sleep 0.2; done
export AWS_ENDPOINT_URL=http://127.0.0.1:$S3PORT AWS_ALLOW_HTTP=true AWS_REGION=us-east-1 \
  AWS_ACCESS_KEY_ID=bench AWS_SECRET_ACCESS_KEY=bench

cat > "$WORK/count.lua" <<'LUA'
done = function(summary, latency, requests)
  io.write(string.format("RESULT requests=%d duration_s=%.2f bytes=%d errors=%d\n",
    summary.requests, summary.duration / 1e6, summary.bytes,
    summary.errors.status + summary.errors.connect + summary.errors.read + summary.errors.write + summary.errors.timeout))
end
LUA

# start_replica DIR [NAME=VALUE...]: one `serve` on DIR at a free port; appends its pid to
# PIDS and its base URL to BASES.
start_replica() {
  local dir=$1; shift
  env TRANSAM_RATE_LIMIT_PER_SEC=0 "$@" "$BIN" serve --data "$dir" --bind 127.0.0.1:0 \
    > "$dir.out" 2> "$dir.err" &
  local pid=$!
  PIDS+=($pid)
  until grep -qs listening "$dir.out"; do
    kill -0 $pid 2>/dev/null || { cat "$dir.err"; exit 1; }
    sleep 0.1
  done
  BASES+=("$(sed -n 's/^listening on //p' "$dir.out")")
  REPLICA_PIDS+=($pid)
}

# sum_wrk KEY FILE...: the sum of KEY over the RESULT lines of wrk outputs.
sum_wrk() {
  local key=$1; shift
  grep -h RESULT "$@" | tr ' ' '\n' | awk -F= -v k="$key" '$1 == k { s += $2 } END { printf "%.2f", s }'
}

# measure NAME: starts configuration NAME (sqlite or scale), loads it, prints
# "FIGURES NAME meta_rps dl_MBps up_MBps" and stops it.
measure() {
  local name=$1
  local run=$WORK/$name-$ROUND
  mkdir -p "$run"
  BASES=() REPLICA_PIDS=()
  local env=()
  if [ "$name" = scale ]; then
    local db=bench_$ROUND
    runuser -u nobody -- "$PGBIN/createdb" -h 127.0.0.1 -p "$PGPORT" -U transam "$db"
    python3 -c "import boto3, sys; boto3.client('s3').create_bucket(Bucket=sys.argv[1])" "bench-$ROUND"
    env=(TRANSAM_DATABASE_URL="postgres://transam@127.0.0.1:$PGPORT/$db"
         TRANSAM_BLOB_STORE="s3://bench-$ROUND/models")
    start_replica "$run/a" "${env[@]}"
    start_replica "$run/b" "${env[@]}"
  else
    start_replica "$run/a"
  fi
  local n=${#BASES[@]}
  TOKEN=$(env "${env[@]}" "$BIN" token create --scope admin --principal bench --data "$run/a")
  local digest
  digest=$(BASE=${BASES[0]} upload "$WORK/models/model-0.safetensors" bench)
  # Warm every replica's blob cache once, as a steady-state registry would be.
  for b in "${BASES[@]}"; do curl -fsS -o /dev/null -H "Authorization: Bearer $TOKEN" "$b/api/v1/models/$digest/download"; done
  local wrks=()
  for i in $(seq 0 $((n - 1))); do
    wrk -t1 -c$((32 / n)) -d"${DURATION}s" -s "$WORK/count.lua" -H "Authorization: Bearer $TOKEN" \
      "${BASES[$i]}/api/v1/models/$digest" > "$run/meta-$i.txt" &
    wrks+=($!)
    wrk -t1 -c$((32 / n)) -d"${DURATION}s" -s "$WORK/count.lua" -H "Authorization: Bearer $TOKEN" \
      "${BASES[$i]}/api/v1/models/$digest/download" > "$run/dl-$i.txt" &
    wrks+=($!)
  done
  # 8 uploaders, 5 distinct models each, to the replicas in turn; timed from the first
  # byte to the last response.
  local t0 t1 ups=()
  t0=$(date +%s.%N)
  for c in $(seq 0 7); do
    ( b=${BASES[$((c % n))]}
      for i in $(seq 1 5); do upload_code "$WORK/models/model-$((c * 5 + i)).safetensors" bench "$b"; done \
        > "$run/up-$c.codes" ) &
    ups+=($!)
  done
  wait "${ups[@]}"
  t1=$(date +%s.%N)
  wait "${wrks[@]}"
  local created bytes
  created=$(cat "$run"/up-*.codes | grep -c '^201$' || true)
  [ "$created" = 40 ] || { echo "$name: only $created of 40 uploads created: $(sort "$run"/up-*.codes | uniq -c)"; exit 1; }
  local errors
  errors=$(sum_wrk errors "$run"/meta-*.txt "$run"/dl-*.txt)
  [ "${errors%.*}" = 0 ] || { echo "$name: $errors wrk errors"; exit 1; }
  bytes=$(cat "$WORK"/models/model-{1..40}.safetensors | wc -c)
  echo "FIGURES $name $(sum_wrk requests "$run"/meta-*.txt) $(sum_wrk duration_s "$run"/meta-0.txt) \
$(sum_wrk bytes "$run"/dl-*.txt) $(sum_wrk duration_s "$run"/dl-0.txt) $bytes $t0 $t1" |
    awk '{ printf "%s %s %.0f %.1f %.1f\n", $1, $2, $3 / $4, $5 / $6 / 1e6, $7 / ($9 - $8) / 1e6 }'
  kill "${REPLICA_PIDS[@]}"; wait "${REPLICA_PIDS[@]}" 2>/dev/null || true
}

echo "model size: $SIZE bytes; $ROUNDS rounds of $DURATION s per configuration; $(nproc) cores shared by everything"
echo "round config  metadata_GET/s download_MB/s upload_MB/s"
for ROUND in $(seq 1 "$ROUNDS"); do
  if [ $((ROUND % 2)) = 1 ]; then order="sqlite scale"; else order="scale sqlite"; fi
  for c in $order; do
    measure "$c" >> "$WORK/figures"
    tail -1 "$WORK/figures" | awk -v r="$ROUND" '{ printf "%5d %-7s %14s %13s %11s\n", r, $2, $3, $4, $5 }'
  done
done
python3 - "$WORK/figures" <<'PY'
import statistics, sys
rows = [l.split() for l in open(sys.argv[1]) if l.startswith("FIGURES")]
by = {"sqlite": [], "scale": []}
for r in rows:
    by[r[1]].append([float(x) for x in r[2:5]])
print("ratios two replicas (PostgreSQL + S3) / one process (SQLite + files), per round, then the median:")
for k, name in enumerate(["metadata GET/s", "download MB/s", "upload MB/s"]):
    q = [b[k] / a[k] for a, b in zip(by["sqlite"], by["scale"])]
    print(f"  {name:15} {' '.join(f'{x:.2f}' for x in q)}  median {statistics.median(q):.2f}")
PY
