#!/usr/bin/env bash
# Single-point query latency with 32 concurrent connections (wrk), on a map imported into a fresh
# mapfused: geb079.bt (0.4 M leaves), or bench/synthetic_map.h's cube of LEAVES leaves at 5 cm.
# Usage: bash bench/run_latency_bench.sh [build-dir] [seconds] [leaves]
# LATENCY_PIN=1 pins the server to CPU 0 and wrk (one thread) to CPU 1, so the load generator does
# not preempt the server (on this 2-core machine the default run shares both cores between them).
set -euo pipefail
cd "$(dirname "$0")/.."
build=${1:-build}
seconds=${2:-20}
leaves=${3:-}
data=${MAPFUSE_DATA_DIR:-../shared/data}
tmp=$(mktemp -d)
trap 'kill $pid 2>/dev/null || true; wait $pid 2>/dev/null || true; rm -rf "$tmp"' EXIT
server_pin=()
wrk_cmd=(wrk -t2)
if [[ "${LATENCY_PIN:-0}" == 1 ]]; then
  server_pin=(taskset -c 0)
  wrk_cmd=(taskset -c 1 wrk -t1)
fi
"${server_pin[@]}" "$build/server/mapfused" --port 0 --port-file "$tmp/port" --db "$tmp/bench.db" --log-level warn \
  --max-import-nodes 100000000 --max-body-bytes 2GiB --max-map-leaves 100000000 ${MAPFUSED_ARGS:-} 2>"$tmp/log" &
pid=$!
for _ in $(seq 100); do [ -s "$tmp/port" ] && break; sleep 0.1; done
port=$(cat "$tmp/port")
if [[ -n "$leaves" ]]; then
  "$build/bench/query_bench" write-ot "$leaves" "$tmp/map.ot"
  curl -sf -XPOST "localhost:$port/v1/maps" -H 'Content-Type: application/json' -d '{"name":"cube","resolution_m":0.05}' >/dev/null
  curl -sf -XPOST "localhost:$port/v1/maps/1/octomap" -H 'Content-Type: application/octet-stream' --data-binary "@$tmp/map.ot" >/dev/null
  # The cube's half side: ceil(cbrt(leaves)) / 2 voxels of 5 cm.
  half=$(awk -v n="$leaves" 'BEGIN { s = exp(log(n) / 3); if (int(s) < s) s = int(s) + 1; printf "%.3f", s / 2 * 0.05 }')
  export QUERY_BOUNDS="-$half,-$half,-$half,$half,$half,$half"
else
  curl -sf -XPOST "localhost:$port/v1/maps" -H 'Content-Type: application/json' -d '{"name":"geb079","resolution_m":0.08}' >/dev/null
  curl -sf -XPOST "localhost:$port/v1/maps/1/octomap" -H 'Content-Type: application/octet-stream' --data-binary "@$data/octomap-samples/geb079.bt" >/dev/null
fi
"${wrk_cmd[@]}" -c32 -d"${seconds}s" --latency -s bench/wrk_point_query.lua "http://127.0.0.1:$port"
