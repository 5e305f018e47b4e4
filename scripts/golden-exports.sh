#!/usr/bin/env bash
# Runs a full label run on a simulated drive and writes every label version
# in every text export format into OUT, with the creation times stripped, so
# that two builds' outputs can be compared byte for byte:
#
#   scripts/golden-exports.sh target/debug/radlab /tmp/after
#   diff -r /tmp/before /tmp/after
#
# RADLAB_BIN: the radlab binary (first argument); OUT: the output folder.
set -euo pipefail
BIN=$(realpath "$1")
OUT=$2
SEED=${SEED:-3}
SECONDS_SIM=${SECONDS_SIM:-12}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
rm -rf "$OUT" && mkdir -p "$OUT"
export RADLAB_DB="sqlite://$work/radlab.db" RADLAB_DATA_DIR="$work/data"
"$BIN" simulate --out "$work/drives" --scenario mixed --seconds "$SECONDS_SIM" --seed "$SEED" >/dev/null
drive=$(ls -d "$work"/drives/*/ | head -1)
"$BIN" ingest "$drive" >/dev/null
"$BIN" label 1 --wait >/dev/null
"$BIN" versions 1 > "$work/versions.jsonl"
python3 - "$work/versions.jsonl" > "$OUT/versions.jsonl" <<'PY'
import json, sys
for line in open(sys.argv[1]):
    v = json.loads(line)
    for k in list(v):
        if k in ("created_us", "published_us"):
            v.pop(k)
    # the doppler stage's fingerprint covers the stored ego rows, which
    # carry their creation time
    p = v.get("params") or {}
    if "ego" in (p.get("other_inputs") or {}):
        p.pop("other_inputs"); p.pop("fingerprint", None)
    print(json.dumps(v, sort_keys=True))
PY
for id in $(python3 -c 'import json,sys; [print(json.loads(l)["id"]) for l in open(sys.argv[1])]' "$work/versions.jsonl"); do
  for fmt in radlab-json ndjson; do
    "$BIN" export "$id" --format "$fmt" --out "$work/v$id.$fmt" >/dev/null
    # creation times are the only clock values in an export
    python3 - "$work/v$id.$fmt" > "$OUT/v$id.$fmt" <<'PY'
import re, sys
text = open(sys.argv[1]).read()
print(re.sub(r'"(created_at|published_at|exported_at)"\s*:\s*"[^"]*"', r'"\1":"-"', text), end="")
PY
  done
  "$BIN" export "$id" --format boreas --out "$OUT/v$id-boreas" >/dev/null
  "$BIN" review-queue "$id" > "$OUT/v$id.queue.jsonl" 2>/dev/null
done
# the radar tracker over the Doppler version (the last radar version)
last=$(python3 -c 'import json,sys; print([json.loads(l)["id"] for l in open(sys.argv[1]) if json.loads(l)["kind"]=="radar"][-1])' "$work/versions.jsonl")
"$BIN" track-radar 1 --boxes "$last" --wait >/dev/null
"$BIN" versions 1 | tail -1 | python3 -c 'import json,sys; v=json.loads(sys.stdin.read()); [v.pop(k) for k in ("created_us","published_us")]; print(json.dumps(v, sort_keys=True))' > "$OUT/tracks.version.json"
tid=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["id"])' "$OUT/tracks.version.json")
"$BIN" export "$tid" --format radlab-json --out "$OUT/tracks.radlab-json" >/dev/null
ls "$OUT" | wc -l
