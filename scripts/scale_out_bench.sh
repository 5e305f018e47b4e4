#!/usr/bin/env bash
# Relabelling throughput with 1, 2 and 4 `radlab worker` processes on
# PostgreSQL (issue 19): 8 simulated drives are ingested once into a fresh
# database; for each worker count every drive's label run is enqueued again
# (the default pipeline) and the wall time until the queue is empty is
# measured. Prints one JSON line per worker count and the per-stage costs
# (job wall time by kind, from the jobs table) of the last round.
#
#   scripts/scale_out_bench.sh [SECONDS_PER_DRIVE] [WORKER_COUNTS]
#   e.g. scripts/scale_out_bench.sh 20 "1 2 4"
#
# Needs the release binary (built here) and the local PostgreSQL server
# (RADLAB_TEST_PG, default postgres://postgres@127.0.0.1:5432/postgres).
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS_PER_DRIVE=${1:-20}
COUNTS=${2:-"1 2 4"}
ADMIN=${RADLAB_TEST_PG:-postgres://postgres@127.0.0.1:5432/postgres}
cargo build --release -q -p radlab-server --bin radlab
BIN=$PWD/target/release/radlab
WORK=$(mktemp -d)
DB=radlab_bench_$$
BASE=${ADMIN%/*}
export RADLAB_DB="$BASE/$DB"
export RADLAB_DATA_DIR="$WORK/data"
export RADLAB_INGEST_ROOTS="$WORK"
psql -q "$ADMIN" -c "CREATE DATABASE $DB"
cleanup() {
  pkill -P $$ -f "radlab worker" 2>/dev/null || true
  psql -q "$ADMIN" -c "DROP DATABASE IF EXISTS $DB WITH (FORCE)" || true
  rm -rf "$WORK"
}
trap cleanup EXIT

SEQS=()
for i in 1 2 3 4 5 6 7 8; do
  case $((i % 3)) in 0) sc=highway;; 1) sc=mixed;; 2) sc=urban;; esac
  "$BIN" simulate --out "$WORK/drives/$i" --scenario "$sc" --seconds "$SECONDS_PER_DRIVE" --seed $((300 + i)) > /dev/null
  dir=$(find "$WORK/drives/$i" -mindepth 1 -maxdepth 1 -type d | head -1)
  sid=$("$BIN" ingest "$dir" --name "bench-$i" | python3 -c 'import json,sys; print(json.load(sys.stdin)["sequence_id"])')
  SEQS+=("$sid")
done
echo "8 drives of ${SECONDS_PER_DRIVE} s ingested into $RADLAB_DB" >&2

pending() {
  psql -tA "$RADLAB_DB" -c "SELECT COUNT(*) FROM jobs WHERE status IN ('queued', 'running')"
}
for n in $COUNTS; do
  round_start=$(psql -tA "$RADLAB_DB" -c "SELECT COALESCE(MAX(id), 0) FROM jobs")
  for sid in "${SEQS[@]}"; do
    # A fresh run each round: stage params that differ from the defaults
    # only in a tag, so no stage output is reused from an earlier round.
    "$BIN" label "$sid" --set "fuse.kbf.radius_m=0.$((700 + n))" > /dev/null
  done
  t0=$(date +%s.%N)
  pids=()
  for _ in $(seq "$n"); do
    RADLAB_SCHEDULER_TICK_MS=0 "$BIN" worker --concurrency 1 2>/dev/null &
    pids+=($!)
  done
  while [ "$(pending)" != "0" ]; do sleep 0.2; done
  t1=$(date +%s.%N)
  kill -TERM "${pids[@]}"; wait "${pids[@]}" 2>/dev/null || true
  jobs=$(psql -tA "$RADLAB_DB" -c "SELECT COUNT(*) FROM jobs WHERE id > $round_start AND status = 'succeeded'")
  failed=$(psql -tA "$RADLAB_DB" -c "SELECT COUNT(*) FROM jobs WHERE id > $round_start AND status <> 'succeeded'")
  python3 - "$n" "$t0" "$t1" "$jobs" "$failed" "$SECONDS_PER_DRIVE" <<'PY'
import json, sys
n, t0, t1, jobs, failed, secs = sys.argv[1:]
wall = float(t1) - float(t0)
print(json.dumps({"workers": int(n), "drives": 8, "drive_s": float(secs), "jobs": int(jobs),
                  "failed": int(failed), "wall_s": round(wall, 2),
                  "drive_seconds_per_wall_second": round(8 * float(secs) / wall, 2)}))
PY
  last_start=$round_start
done
echo "per-stage job wall time of the last round (kind, jobs, total s, mean s):" >&2
psql -tA -F ' ' "$RADLAB_DB" -c "SELECT kind, COUNT(*), ROUND(SUM(finished_us - started_us) / 1e6, 2), \
  ROUND(AVG(finished_us - started_us) / 1e6, 3) FROM jobs WHERE id > $last_start AND status = 'succeeded' \
  GROUP BY kind ORDER BY 3 DESC" >&2
