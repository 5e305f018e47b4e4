#!/usr/bin/env bash
# Wall time of one label run (the default pipeline, one embedded worker:
# `radlab label SEQ --wait`) on a simulated drive, with each stage's job
# wall time from the jobs table (issue 18: "the whole label run of a 60 s
# highway drive"). The drive is simulated and ingested first (not timed).
#
#   scripts/label_run_bench.sh [SECONDS] [SCENARIO] [SEED] [path/to/radlab]
#   e.g. scripts/label_run_bench.sh 60 highway 401
#
# Defaults: 60 s, highway, seed 401 (never tuned on), target/release/radlab
# (built here when that default is used). SQLite in a scratch directory,
# removed on exit.
set -euo pipefail
cd "$(dirname "$0")/.."
SECS=${1:-60}
SCENARIO=${2:-highway}
SEED=${3:-401}
BIN=${4:-}
if [ -z "$BIN" ]; then
  cargo build --release -q -p radlab-server --bin radlab
  BIN=$PWD/target/release/radlab
fi
BIN=$(realpath "$BIN")
WORK=$(mktemp -d /tmp/radlab-label-bench.XXXXXX)
trap 'rm -rf "$WORK"' EXIT
export RADLAB_DB="sqlite://$WORK/radlab.db" RADLAB_DATA_DIR="$WORK/data" RADLAB_INGEST_ROOTS="$WORK"
"$BIN" simulate --out "$WORK/drive" --scenario "$SCENARIO" --seconds "$SECS" --seed "$SEED" > /dev/null
dir=$(find "$WORK/drive" -mindepth 1 -maxdepth 1 -type d | head -1)
sid=$("$BIN" ingest "$dir" 2>/dev/null | python3 -c 'import json,sys; print(json.load(sys.stdin)["sequence_id"])')
t0=$(date +%s.%N)
"$BIN" label "$sid" --wait > "$WORK/run.json" 2>/dev/null
t1=$(date +%s.%N)
python3 - "$WORK/radlab.db" "$t0" "$t1" "$SECS" "$SCENARIO" "$SEED" "$WORK/run.json" <<'PY'
import json, sqlite3, sys
db, t0, t1, secs, scenario, seed, run = sys.argv[1:]
failed = json.load(open(run)).get("failed", [])
con = sqlite3.connect(db)
rows = con.execute("SELECT kind, (finished_us - started_us) / 1e6, result_json FROM jobs "
                   "WHERE status = 'succeeded' ORDER BY id").fetchall()
wall = float(t1) - float(t0)
scans = con.execute("SELECT COUNT(*) FROM radar_scans").fetchone()[0]
doppler = {}
for k, s, r in rows:
    if k == "doppler":
        r = json.loads(r)
        boxes = r.get("doppler_estimated", 0) + r.get("doppler_rejected", 0)
        doppler = {"radar_scans": scans, "boxes": boxes, "scans_per_s": round(scans / s, 1),
                   "boxes_per_s": round(boxes / s, 1),
                   "ego_estimated_in_pass": r.get("ego_estimated_in_pass"),
                   "timing_s": {k: round(v, 2) for k, v in r.get("timing_s", {}).items()}}
print(json.dumps({"drive_s": float(secs), "scenario": scenario, "seed": int(seed),
                  "label_run_wall_s": round(wall, 2), "failed": failed,
                  "stages_s": {k: round(s, 2) for k, s, _ in rows}, "doppler": doppler}))
PY
