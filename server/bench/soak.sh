#!/usr/bin/env bash
# Audit soak (see docs/registry.md, "Audit soak"): the release server on a fresh data
# directory, two principals (line-a, line-b: tokens minted with `token create
# --principal`, each with models:write, runs:write and models:read) and an admin token
# that only reads the log. For DURATION s, concurrent clients of line-a write what is
# theirs to write and clients of line-b try line-a's things, counting every answer:
#   line-a  uploads (distinct models, 201) · PATCHes of a model's description (200) ·
#           yank / un-yank of another model in turn (200 each) · runs: create (201),
#           three episodes (201 each), complete (200)
#   line-b  PATCH, yank, un-yank of line-a's models, episodes and completion of a run of
#           line-a's (each must be 403)
# Any other status stops the run. Then it reads GET /api/v1/audit as admin, paged, per
# principal, and counts the records by outcome: ok must equal line-a's successful writes
# and refused line-b's refusals, exactly. Prints both and exits non-zero if they differ.
# Needs curl and jq. Usage: server/bench/soak.sh [DURATION]   (default 30)
DURATION=${1:-30}
source "$(dirname "$0")/lib.sh" bench_models
# Small models (hidden 16): the soak is about the write path's records, not bandwidth.
"$EXAMPLES/bench_models" "$WORK/models" 2000 16
mint() { "$BIN" token create --scope "$2" --principal "$1" --data "$WORK/data" 2> /dev/null; }
ADMIN=$(mint soak-admin admin)
A=$(mint line-a models:write,runs:write,models:read)
B=$(mint line-b models:write,runs:write,models:read)
# One client, one token per principal: the per-token rate limit would refuse most of the
# load, so it is off (as in load.sh); every other limit keeps its default.
serve TRANSAM_RATE_LIMIT_PER_SEC=0

# req TOKEN METHOD PATH [JSON]: sends a request; prints its status.
req() {
  local data=()
  [ -n "${4:-}" ] && data=(-H 'Content-Type: application/json' --data "$4")
  curl -sS -o /dev/null -w '%{http_code}' -X "$2" -H "Authorization: Bearer $1" "${data[@]}" "$BASE$3"
}
# expect WANT STATUS WHAT: records the answer in the client's log ($LOG), or stops all.
expect() {
  if [ "$2" = "$1" ]; then echo "$3" >> "$LOG"
  else echo "unexpected: $3 answered $2 (expected $1)" | tee -a "$WORK/unexpected"; fi
}
upload_as() { # TOKEN FILE CELL
  curl -sS -o /dev/null -w '%{http_code}' -H "Authorization: Bearer $1" \
    -H 'Content-Type: application/octet-stream' --data-binary "@$2" "$BASE/api/v1/models?cell=$3"
}
digest_of() { sha256sum "$1" | cut -d' ' -f1; }

# The seeds: two of line-a's models (one for PATCHes, one for yanks) and a run of
# line-a's that line-b keeps trying to complete; their writes count too.
LOG=$WORK/seed.log
expect 201 "$(upload_as "$A" "$WORK/models/model-0.safetensors" line-a)" ok
expect 201 "$(upload_as "$A" "$WORK/models/model-1.safetensors" line-a)" ok
PATCHED=$(digest_of "$WORK/models/model-0.safetensors")
YANKED=$(digest_of "$WORK/models/model-1.safetensors")
RUN_BODY='{"target_cell": "line-a", "instance": {"driver": "sim", "phi": 0.1}, "sources": ["'$PATCHED'"], "method": "transam", "client_version": "soak", "state_dim": 8}'
COMPLETE_BODY='{"theta_agg": [[0.5,0.5,0.5,0.5,0.5,0.5,0.5,0.5],[0.5,0.5,0.5,0.5,0.5,0.5,0.5,0.5]], "row_labels": ["s", "aux"]}'
# create_run TOKEN: prints the new run's id (201) or nothing.
create_run() {
  curl -sS -H "Authorization: Bearer $1" -H 'Content-Type: application/json' \
    --data "$RUN_BODY" "$BASE/api/v1/runs" | jq -r '.id // empty'
}
OPEN_RUN=$(create_run "$A")
[ -n "$OPEN_RUN" ] || { echo "the seed run was not created"; exit 1; }
echo ok >> "$LOG"

END=$(($(date +%s) + DURATION))
running() { [ "$(date +%s)" -lt "$END" ] && [ ! -s "$WORK/unexpected" ]; }
episode() { echo '{"index": '"$1"', "return": -1.5, "success": false, "steps": 10}'; }
CLIENTS=()
client() { # NAME: runs the function of that name in the background with a log of its own
  ( LOG=$WORK/$1-${#CLIENTS[@]}.log; : > "$LOG"; "$1" ) &
  CLIENTS+=($!)
}
uploads() {
  local i=2
  while running && [ -e "$WORK/models/model-$i.safetensors" ]; do
    expect 201 "$(upload_as "$A" "$WORK/models/model-$i.safetensors" line-a)" ok
    i=$((i + 1))
  done
}
patches() {
  local n=0
  while running; do
    n=$((n + 1))
    expect 200 "$(req "$A" PATCH "/api/v1/models/$PATCHED" '{"description": "soak '$n'"}')" ok
  done
}
yanks() {
  while running; do
    expect 200 "$(req "$A" PUT "/api/v1/models/$YANKED/yank" '{"reason": "soak"}')" ok
    expect 200 "$(req "$A" DELETE "/api/v1/models/$YANKED/yank")" ok
  done
}
runs() {
  local id e
  while running; do
    id=$(create_run "$A")
    [ -n "$id" ] || { echo "unexpected: a run was not created" >> "$WORK/unexpected"; break; }
    echo ok >> "$LOG"
    for e in 1 2 3; do
      expect 201 "$(req "$A" POST "/api/v1/runs/$id/episodes" "$(episode $e)")" ok
    done
    expect 200 "$(req "$A" POST "/api/v1/runs/$id/complete" "$COMPLETE_BODY")" ok
  done
}
hostile() {
  local n=0
  while running; do
    n=$((n + 1))
    expect 403 "$(req "$B" PATCH "/api/v1/models/$PATCHED" '{"description": "not yours"}')" refused
    expect 403 "$(req "$B" PUT "/api/v1/models/$YANKED/yank" '{"reason": "not yours"}')" refused
    expect 403 "$(req "$B" DELETE "/api/v1/models/$YANKED/yank")" refused
    expect 403 "$(req "$B" POST "/api/v1/runs/$OPEN_RUN/episodes" "$(episode "$n")")" refused
    expect 403 "$(req "$B" POST "/api/v1/runs/$OPEN_RUN/complete" "$COMPLETE_BODY")" refused
  done
}
for c in uploads patches yanks runs hostile hostile; do client $c; done
wait "${CLIENTS[@]}"   # not a bare `wait`: that would wait for the server too
if [ -s "$WORK/unexpected" ]; then cat "$WORK/unexpected"; exit 1; fi

# audit_count PRINCIPAL OUTCOME: that principal's records with that outcome (all pages).
audit_count() {
  local page='' total=0 body
  while :; do
    body=$(curl -sS -H "Authorization: Bearer $ADMIN" \
      "$BASE/api/v1/audit?principal=$1&limit=500${page:+&page_token=$page}")
    total=$((total + $(jq --arg o "$2" '[.records[] | select(.outcome == $o)] | length' <<< "$body")))
    page=$(jq -r '.next_page_token // empty' <<< "$body")
    [ -n "$page" ] || break
  done
  echo "$total"
}
count() { cat "$WORK"/*.log | grep -cx "$1" || true; }
echo "soak: ${DURATION} s, 6 clients (4 of line-a's writing, 2 of line-b's refused); revision $(git rev-parse --short HEAD)$(git diff --quiet HEAD -- server || echo ' + uncommitted changes')"
for f in "$WORK"/*.log; do
  echo "  $(basename "$f" .log): $(wc -l < "$f") answers"
done
WRITES=$(count ok)
REFUSALS=$(count refused)
AUDIT_OK=$(( $(audit_count line-a ok) + $(audit_count line-b ok) ))
AUDIT_REFUSED=$(( $(audit_count line-a refused) + $(audit_count line-b refused) ))
echo "client side: successful writes $WRITES, refusals $REFUSALS"
echo "audit log:   outcome ok $AUDIT_OK, outcome refused $AUDIT_REFUSED"
if [ "$WRITES" = "$AUDIT_OK" ] && [ "$REFUSALS" = "$AUDIT_REFUSED" ]; then
  echo "equal: audit records = successful writes + refusals ($((WRITES + REFUSALS)))"
else
  echo "DIFFERENT"
  exit 1
fi
