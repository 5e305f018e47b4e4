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
export RADLAB_DB="$work/radlab.db" RADLAB_DATA_DIR="$work/data"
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
        if k in ("created_at", "published_at", "updated_at") or k.endswith("_at"):
            v.pop(k)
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
done
ls "$OUT" | wc -l
