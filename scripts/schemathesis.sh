#!/usr/bin/env bash
# A bounded schemathesis run against a real `radlab serve`: every operation
# of the server's own /api/v1/openapi.json is called with generated (valid
# and invalid) parameters and bodies, signed in as an admin, and each answer
# must be no 5xx, of a documented status, of a documented content type and
# match its documented schema.
#
# The server runs on a free loopback port over a fresh temporary database
# that holds one short simulated drive (its radar scans, lidar frames and
# truth radar boxes as a label version, with the review queue computed), so
# that routes with ids also answer 200 for some of the generated requests.
#
# Environment (all optional):
#   RADLAB_BIN                      the radlab binary (default: $CARGO_TARGET_DIR or
#                                   target, then debug/radlab)
#   RADLAB_TEST_PYTHON              a Python with schemathesis (default: .venv-test,
#                                   made from scripts/requirements-test.txt when missing)
#   RADLAB_SCHEMATHESIS_EXAMPLES    --max-examples per operation and phase (default 30)
#   RADLAB_SCHEMATHESIS_SEED        the seed (default 20261222): a run is reproducible
#   RADLAB_SCHEMATHESIS_TIME_LIMIT  seconds schemathesis may take before it is killed
#                                   and the run fails (default 180)
#   RADLAB_SCHEMATHESIS_REPORT      a directory for schemathesis' JUnit and NDJSON reports
#   RADLAB_SCHEMATHESIS_ARGS        more `st run` arguments (e.g. --include-path-regex ...)
#   RADLAB_SCHEMATHESIS_KEEP        set: keep the temporary directory (database, server log)
#
# Exit status: 0 when schemathesis found nothing, non-zero otherwise.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"

BIN="${RADLAB_BIN:-${CARGO_TARGET_DIR:-$ROOT/target}/debug/radlab}"
if [ ! -x "$BIN" ]; then
  echo "schemathesis.sh: no radlab binary at $BIN (cargo build -p radlab-server, or set RADLAB_BIN)" >&2
  exit 2
fi
if [ -n "${RADLAB_TEST_PYTHON:-}" ]; then
  PY="$RADLAB_TEST_PYTHON"
else
  PY="$ROOT/.venv-test/bin/python"
  if [ ! -x "$PY" ]; then
    python3 -m venv "$ROOT/.venv-test"
  fi
  if ! "$PY" -c 'import schemathesis' 2>/dev/null; then
    "$PY" -m pip install --quiet --disable-pip-version-check -r "$ROOT/scripts/requirements-test.txt"
  fi
fi
if ! "$PY" -c 'import schemathesis' 2>/dev/null; then
  echo "schemathesis.sh: $PY has no schemathesis (pip install -r scripts/requirements-test.txt)" >&2
  exit 2
fi
EXAMPLES="${RADLAB_SCHEMATHESIS_EXAMPLES:-30}"
SEED="${RADLAB_SCHEMATHESIS_SEED:-20261222}"
TIME_LIMIT="${RADLAB_SCHEMATHESIS_TIME_LIMIT:-180}"

WORK="$(mktemp -d "${TMPDIR:-/tmp}/radlab-schemathesis.XXXXXX")"
SERVER_PID=""
cleanup() {
  if [ -n "$SERVER_PID" ] && kill -0 "$SERVER_PID" 2>/dev/null; then
    kill "$SERVER_PID" 2>/dev/null || true
    wait "$SERVER_PID" 2>/dev/null || true
  fi
  if [ -n "${RADLAB_SCHEMATHESIS_KEEP:-}" ]; then
    echo "schemathesis.sh: kept $WORK" >&2
  else
    rm -rf "$WORK"
  fi
}
trap cleanup EXIT

# Everything the server and the CLI write is below $WORK (the server's
# working directory is also its only ingest root).
cd "$WORK"
export RADLAB_DB="sqlite://$WORK/radlab-data/radlab.db"
export RADLAB_DATA_DIR="$WORK/radlab-data"
unset RADLAB_INGEST_ROOTS RADLAB_ALLOWED_HOSTS RADLAB_CORS_ORIGINS
# Schemathesis sends many requests from one address; none fails
# authentication on purpose, but a generated Authorization header
# parameter could, and the limiter's 429 would then hide every later answer.
export RADLAB_AUTH_FAILURES_PER_MINUTE=1000000

json_field() { "$PY" -c 'import json,sys; print(json.load(sys.stdin)[sys.argv[1]])' "$1"; }

echo "schemathesis.sh: seeding $WORK" >&2
"$BIN" simulate --out "$WORK/sim" --scenario mixed --seconds 2 --seed 11 --tiny-lidar >"$WORK/sim.json"
DRIVE="$(json_field path <"$WORK/sim.json")"
"$BIN" ingest "$DRIVE" --name schemathesis >"$WORK/ingest.json"
SEQ="$(json_field sequence_id <"$WORK/ingest.json")"
"$BIN" import-labels "$SEQ" --file "$DRIVE/groundtruth/radar_boxes.json" --kind radar >"$WORK/import.json"
VERSION="$(json_field label_version_id <"$WORK/import.json")"
"$BIN" review-queue "$VERSION" --limit 1 >/dev/null
TOKEN="$("$BIN" user add schemathesis --role admin | json_field token)"

"$BIN" serve --addr 127.0.0.1:0 --workers 0 >"$WORK/serve.out" 2>"$WORK/serve.log" &
SERVER_PID=$!
URL=""
for _ in $(seq 1 100); do
  if [ -s "$WORK/serve.out" ]; then
    URL="$(head -n 1 "$WORK/serve.out" | json_field url)"
    URL="${URL%/}"
    break
  fi
  if ! kill -0 "$SERVER_PID" 2>/dev/null; then break; fi
  sleep 0.1
done
if [ -z "$URL" ]; then
  echo "schemathesis.sh: radlab serve did not start:" >&2
  cat "$WORK/serve.log" >&2
  exit 2
fi
echo "schemathesis.sh: radlab serve at $URL" >&2

# Ids and keys of the seeded data: mixed into the generated path
# parameters (with a probability, so that made-up ids are tried too).
api_get() { curl -fsS -H "Authorization: Bearer $TOKEN" "$URL/api/v1$1"; }
api_get "/label-versions/$VERSION/scans?limit=5" >"$WORK/scans.json"
api_get "/label-versions/$VERSION/export" >"$WORK/export.json"
"$PY" - "$WORK" "$SEQ" "$VERSION" <<'EOF' >"$WORK/schemathesis.toml"
import json, sys
work, seq, version = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
scans = json.load(open(f"{work}/scans.json"))["items"]
timestamps = [s["timestamp_us"] for s in scans]
doc = json.load(open(f"{work}/export.json"))
tracks = sorted({b["track_id"] for s in doc["scans"] for b in s["boxes"] if b.get("track_id")})[:5]
ids = sorted({1, 2, 3, seq, version})
# A job's event stream lasts until the job ends (never, without a worker):
# its first event is enough to check.
print("max-stream-events = 1")
print("[dictionaries.ids]")
print("values = " + json.dumps(ids))
print("[dictionaries.timestamps]")
print("values = " + json.dumps(timestamps))
print("[dictionaries.tracks]")
print("values = " + json.dumps(tracks))
print("[parameters]")
for name in ["id", "a", "b", "edit_id", "version"]:
    print(f'"{name}" = {{ dictionary = "ids", probability = 0.6 }}')
print('"timestamp_us" = { dictionary = "timestamps", probability = 0.6 }')
print('"track_id" = { dictionary = "tracks", probability = 0.6 }')
EOF

REPORT_ARGS=()
if [ -n "${RADLAB_SCHEMATHESIS_REPORT:-}" ]; then
  mkdir -p "$RADLAB_SCHEMATHESIS_REPORT"
  REPORT_ARGS=(--report junit,ndjson --report-dir "$RADLAB_SCHEMATHESIS_REPORT")
fi
# shellcheck disable=SC2206
EXTRA_ARGS=(${RADLAB_SCHEMATHESIS_ARGS:-})

echo "schemathesis.sh: st run, at most $EXAMPLES examples per operation, seed $SEED, at most $TIME_LIMIT s" >&2
set +e
timeout --kill-after=10 "$TIME_LIMIT" \
  "$PY" -m schemathesis.cli --config-file "$WORK/schemathesis.toml" run "$URL/api/v1/openapi.json" \
  --header "Authorization: Bearer $TOKEN" \
  --checks not_a_server_error,response_schema_conformance,status_code_conformance,content_type_conformance \
  --max-examples "$EXAMPLES" \
  --seed "$SEED" \
  --generation-database none \
  --workers 1 \
  --request-timeout 30 \
  --no-color \
  "${REPORT_ARGS[@]}" "${EXTRA_ARGS[@]}"
STATUS=$?
set -e
if [ "$STATUS" -eq 124 ] || [ "$STATUS" -eq 137 ]; then
  echo "schemathesis.sh: schemathesis took longer than $TIME_LIMIT s and was stopped" >&2
fi
if ! kill -0 "$SERVER_PID" 2>/dev/null; then
  echo "schemathesis.sh: radlab serve exited during the run" >&2
  STATUS=1
fi
if [ "$STATUS" -ne 0 ]; then
  echo "schemathesis.sh: the server's errors and panics:" >&2
  grep -E "panicked|ERROR" "$WORK/serve.log" | head -n 40 >&2 || true
fi
exit "$STATUS"
