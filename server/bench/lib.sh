# Sourced by the registry benchmarks: `source "$(dirname "$0")/lib.sh" [EXAMPLE...]`.
# Builds the release server and the named examples (from server/examples), then sets BIN
# (the server), EXAMPLES (their directory) and WORK (a temp dir removed on exit together
# with the server that `serve` started). Runs from the workspace root.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
TARGET=${CARGO_TARGET_DIR:-target}
cargo build --release -q -p transam-registry --bin transam-registry $(printf -- '--example %s ' "$@")
BIN=$TARGET/release/transam-registry
EXAMPLES=$TARGET/release/examples
WORK=$(mktemp -d)
SERVER=
# The EXIT trap; a script that needs more cleanup sets its own trap and calls this from it.
cleanup() { [ -n "$SERVER" ] && kill $SERVER 2>/dev/null; rm -rf "$WORK"; }
trap cleanup EXIT

# serve [NAME=VALUE...]: starts `transam-registry serve` on $WORK/data at a free loopback
# port with these environment variables, waits until it listens and sets SERVER (its pid),
# BASE (http://ADDR) and ADDR. Its stdout and stderr go to $WORK/serve.{out,err}.
serve() {
  rm -f "$WORK/serve.out"   # no stale "listening" line from the last server
  env "$@" "$BIN" serve --data "$WORK/data" --bind 127.0.0.1:0 > "$WORK/serve.out" 2> "$WORK/serve.err" &
  SERVER=$!
  until grep -qs listening "$WORK/serve.out"; do
    kill -0 $SERVER 2>/dev/null || { cat "$WORK/serve.err"; exit 1; }
    sleep 0.1
  done
  BASE=$(sed -n 's/^listening on //p' "$WORK/serve.out")
  ADDR=${BASE#http://}
}

stop_server() { kill $SERVER; wait $SERVER 2>/dev/null || true; SERVER=; }

# upload FILE CELL: uploads a model file with $TOKEN; prints its digest.
upload() {
  curl -sS -H "Authorization: Bearer $TOKEN" -H 'Content-Type: application/octet-stream' \
    --data-binary "@$1" "$BASE/api/v1/models?cell=$2" | sed 's/.*"digest":"\([0-9a-f]*\)".*/\1/'
}

# upload_code FILE CELL [BASE]: uploads a model file with $TOKEN to BASE (default $BASE);
# prints the HTTP status.
upload_code() {
  curl -sS -o /dev/null -w '%{http_code}\n' -H "Authorization: Bearer $TOKEN" \
    -H 'Content-Type: application/octet-stream' --data-binary "@$1" "${3:-$BASE}/api/v1/models?cell=$2"
}
