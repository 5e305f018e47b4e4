#!/usr/bin/env bash
# Load harness on loopback (issue 20): radar scan images of a simulated
# drive served by a release `radlab serve`, hit with wrk at 32 and 128
# connections, cold (image cache off: every request renders) and warm
# (every scan viewed once before). Bounded: each wrk run lasts DURATION
# seconds (default 10) with a 5 s request timeout; the server and the
# scratch directory are removed on exit, whatever happens.
#
#   scripts/load.sh [path/to/radlab]     (default target/release/radlab)
#
# Needs wrk (Debian: apt-get install -y wrk), curl, python3.
# Then a label import of IMPORT_BOXES boxes (default 345000, ~100 MB of
# radlab-json with every optional box field, over the drive's radar scans),
# timed end to end with curl.
# Then mixed routes (scan pages, images, boxes, exports) at each CONNS, and
# with SOAK_SECONDS > 0 a soak of that mix at 32 connections with the
# server's memory sampled every minute.
# Environment: PARTS (default "images mixed import": which parts run),
# DURATION (s per run), SECONDS_SIM (drive length, default 20),
# CONNS (default "32 128"), THREADS (wrk threads, default 2), KEEP=1 keeps
# the scratch directory.
set -euo pipefail

BIN=${1:-target/release/radlab}
BIN=$(realpath "$BIN")
DURATION=${DURATION:-10}
SECONDS_SIM=${SECONDS_SIM:-20}
CONNS=${CONNS:-"32 128"}
THREADS=${THREADS:-2}
command -v wrk >/dev/null || { echo "wrk is missing (apt-get install -y wrk)" >&2; exit 2; }

WORK=$(mktemp -d /tmp/radlab-load.XXXXXX)
SERVER_PID=""
cleanup() {
    if [ -n "$SERVER_PID" ]; then kill "$SERVER_PID" 2>/dev/null || true; wait "$SERVER_PID" 2>/dev/null || true; fi
    [ "${KEEP:-0}" = 1 ] || rm -rf "$WORK"
}
trap cleanup EXIT
export RADLAB_DB="sqlite://$WORK/radlab.db" RADLAB_DATA_DIR="$WORK/data" RADLAB_INGEST_ROOTS="$WORK"
cd "$WORK"

echo "# simulating a ${SECONDS_SIM} s drive and ingesting it" >&2
"$BIN" simulate --out "$WORK/drive" --seconds "$SECONDS_SIM" --seed 7 --tiny-lidar >/dev/null
SEQ_DIR=$(find "$WORK/drive" -mindepth 1 -maxdepth 1 -type d | head -1)
"$BIN" ingest "$SEQ_DIR" >/dev/null
TOKEN=$("$BIN" user add load --role viewer | python3 -c 'import json,sys; print(json.load(sys.stdin)["token"])')
ADMIN=$("$BIN" user add loadadmin --role admin | python3 -c 'import json,sys; print(json.load(sys.stdin)["token"])')

rss_kb() { awk '/VmRSS/ {print $2}' "/proc/$SERVER_PID/status"; }

start_server() { # $1: image cache MiB
    RADLAB_IMAGE_CACHE_MB=$1 "$BIN" serve --addr 127.0.0.1:0 --workers 0 >"$WORK/serve.out" 2>"$WORK/serve.err" &
    SERVER_PID=$!
    for _ in $(seq 100); do
        [ -s "$WORK/serve.out" ] && break
        sleep 0.1
    done
    URL=$(python3 -c 'import json,sys; print(json.loads(open(sys.argv[1]).readline())["url"].rstrip("/"))' "$WORK/serve.out")
}

stop_server() {
    kill "$SERVER_PID"; wait "$SERVER_PID" 2>/dev/null || true; SERVER_PID=""
}

scan_ids() {
    curl -sf -H "Authorization: Bearer $TOKEN" "$URL/api/v1/sequences/1/radar-scans?limit=10000" |
        python3 -c 'import json,sys; print(" ".join(str(s["id"]) for s in json.load(sys.stdin)["items"]))'
}

# The end of every wrk script: one RESULT line of the run's figures.
write_done_lua() {
    cat <<'EOF'
done = function(summary, latency, requests)
  local e = summary.errors
  io.write(string.format("RESULT requests=%d rps=%.1f p50_ms=%.1f p99_ms=%.1f errors=%d non2xx=%d\n",
    summary.requests, summary.requests / (summary.duration / 1e6),
    latency:percentile(50) / 1000, latency:percentile(99) / 1000,
    e.connect + e.read + e.write + e.timeout, e.status))
end
EOF
}

# wrk script: every request the next scan's cartesian.png, round robin.
write_lua() { # $@: scan ids
    cat >"$WORK/scans.lua" <<EOF
local ids = {$(echo "$@" | tr ' ' ',')}
local i = 0
request = function()
  i = i + 1
  return wrk.format("GET", "/api/v1/radar-scans/" .. ids[(i % #ids) + 1] .. "/cartesian.png",
    {["Authorization"] = "Bearer $TOKEN"})
end
EOF
    write_done_lua >>"$WORK/scans.lua"
}

run() { # $1: label
    for c in $CONNS; do
        before=$(rss_kb)
        line=$(wrk -t"$THREADS" -c"$c" -d"${DURATION}s" --timeout 5s --latency -s "$WORK/scans.lua" "$URL" | grep '^RESULT')
        after=$(rss_kb)
        echo "$1 conns=$c ${line#RESULT } rss_before_mb=$((before / 1024)) rss_after_mb=$((after / 1024))"
    done
}

want() { case " ${PARTS:-images mixed import} " in *" $1 "*) return 0;; esac; return 1; }

if want images; then
echo "# cold: image cache off, every request decodes and renders" >&2
start_server 0
IDS=$(scan_ids)
write_lua $IDS
echo "scans=$(echo $IDS | wc -w) duration_s=$DURATION"
run cold
stop_server

echo "# warm: every scan viewed once, then the same load" >&2
start_server 256
for id in $IDS; do
    curl -sf -o /dev/null -H "Authorization: Bearer $TOKEN" "$URL/api/v1/radar-scans/$id/cartesian.png"
done
run warm
stop_server
fi

# Mixed routes, as reviewers and training jobs use them: scan pages, scan
# images (cache on), a scan's boxes, the label version's export.
write_mixed_lua() { # $1: label version, $@: scan ids
    local v=$1; shift
    cat >"$WORK/mixed.lua" <<EOF
local ids = {$(echo "$@" | tr ' ' ',')}
local i = 0
request = function()
  i = i + 1
  local id = ids[(i % #ids) + 1]
  local k = i % 4
  local path
  if k == 0 then path = "/api/v1/sequences/1/radar-scans?limit=50&offset=" .. ((i * 7) % #ids)
  elseif k == 1 then path = "/api/v1/radar-scans/" .. id .. "/cartesian.png"
  elseif k == 2 then path = "/api/v1/label-versions/$v/scans?limit=50"
  else path = "/api/v1/label-versions/$v/export" end
  return wrk.format("GET", path, {["Authorization"] = "Bearer $TOKEN", ["Accept-Encoding"] = "gzip"})
end
EOF
    write_done_lua >>"$WORK/mixed.lua"
}

if want mixed; then
echo "# mixed: scan pages, images, a version's scans, its export" >&2
start_server 256
IDS=${IDS:-$(scan_ids)}
VERSION=$(curl -sf -H "Authorization: Bearer $TOKEN" "$URL/api/v1/sequences/1/label-versions" |
    python3 -c 'import json,sys; print(json.load(sys.stdin)["items"][0]["id"])')
write_mixed_lua "$VERSION" $IDS
for c in $CONNS; do
    before=$(rss_kb)
    line=$(wrk -t"$THREADS" -c"$c" -d"${DURATION}s" --timeout 5s --latency -s "$WORK/mixed.lua" "$URL" | grep '^RESULT')
    after=$(rss_kb)
    echo "mixed conns=$c ${line#RESULT } rss_before_mb=$((before / 1024)) rss_after_mb=$((after / 1024))"
done
if [ "${SOAK_SECONDS:-0}" -gt 0 ]; then
    # The soak: the mixed load at 32 connections for SOAK_SECONDS, the
    # server's resident memory sampled every 60 s.
    echo "# soak: ${SOAK_SECONDS} s of mixed load at 32 connections" >&2
    samples="$(($(rss_kb) / 1024))"
    wrk -t"$THREADS" -c32 -d"${SOAK_SECONDS}s" --timeout 5s --latency -s "$WORK/mixed.lua" "$URL" >"$WORK/soak.out" &
    WRK_PID=$!
    while kill -0 "$WRK_PID" 2>/dev/null; do
        sleep 60
        if kill -0 "$WRK_PID" 2>/dev/null; then samples="$samples,$(($(rss_kb) / 1024))"; fi
    done
    wait "$WRK_PID" || true
    line=$(grep '^RESULT' "$WORK/soak.out")
    echo "soak seconds=${SOAK_SECONDS} conns=32 ${line#RESULT } rss_mb_every_60s=[$samples] rss_after_mb=$(($(rss_kb) / 1024))"
fi
stop_server
fi

want import || exit 0
echo "# label import: $((${IMPORT_BOXES:-345000})) boxes" >&2
start_server 0
curl -sf -H "Authorization: Bearer $TOKEN" "$URL/api/v1/sequences/1/radar-scans?limit=10000" >"$WORK/scans.json"
python3 - "$WORK/scans.json" "${IMPORT_BOXES:-345000}" >"$WORK/import.json" <<'PY'
import json, random, sys
stamps = [s["timestamp_us"] for s in json.load(open(sys.argv[1]))["items"]]
n = int(sys.argv[2]); rng = random.Random(1); scans = []
for i, t in enumerate(stamps):
    k = n // len(stamps) + (1 if i < n % len(stamps) else 0)
    scans.append({"timestamp_us": t, "boxes": [{
        "track_id": f"t{j}", "class": rng.choice(["Car", "Pedestrian", "Cyclist"]),
        "x": rng.uniform(-80, 80), "y": rng.uniform(-80, 80), "z": 0.5, "yaw": rng.uniform(-3, 3),
        "l": 4.5, "w": 1.9, "h": 1.6, "vx": 3.0, "vy": -0.5, "score": 0.9, "t_us": t + 100,
        "doppler": {"v_long": 3.1, "pairs_used": 5, "pairs_total": 8}, "source": "load"} for j in range(k)]})
json.dump({"format": "radlab-json", "version": 1, "frame": "radar", "kind": "predictions", "scans": scans}, sys.stdout)
PY
size=$(stat -c %s "$WORK/import.json")
before=$(rss_kb)
t=$(curl -s -o "$WORK/import.out" -w '%{http_code} %{time_total}' -H "Authorization: Bearer $ADMIN" \
    -H 'content-type: application/json' --data-binary @"$WORK/import.json" "$URL/api/v1/sequences/1/label-versions")
after=$(rss_kb)
code=${t% *}; secs=${t#* }
python3 -c "import sys; n=${IMPORT_BOXES:-345000}; s=float('$secs'); print(f'import boxes={n} bytes=$size status=$code seconds={s:.2f} boxes_per_s={n/s:.0f} rss_before_mb=$((before / 1024)) rss_after_mb=$((after / 1024))')"
stop_server
