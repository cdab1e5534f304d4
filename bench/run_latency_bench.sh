#!/usr/bin/env bash
# Single-point query latency with 32 concurrent connections (wrk), on geb079.bt imported into a
# fresh mapfused. Usage: bash bench/run_latency_bench.sh [build-dir] [seconds]
set -euo pipefail
cd "$(dirname "$0")/.."
build=${1:-build}
seconds=${2:-20}
data=${MAPFUSE_DATA_DIR:-../shared/data}
tmp=$(mktemp -d)
trap 'kill $pid 2>/dev/null || true; wait $pid 2>/dev/null || true; rm -rf "$tmp"' EXIT
"$build/server/mapfused" --port 0 --port-file "$tmp/port" --db "$tmp/bench.db" --log-level warn ${MAPFUSED_ARGS:-} 2>"$tmp/log" &
pid=$!
for _ in $(seq 100); do [ -s "$tmp/port" ] && break; sleep 0.1; done
port=$(cat "$tmp/port")
curl -sf -XPOST "localhost:$port/v1/maps" -H 'Content-Type: application/json' -d '{"name":"geb079","resolution_m":0.08}' >/dev/null
curl -sf -XPOST "localhost:$port/v1/maps/1/octomap" -H 'Content-Type: application/octet-stream' --data-binary "@$data/octomap-samples/geb079.bt" >/dev/null
wrk -t2 -c32 -d"${seconds}s" --latency -s bench/wrk_point_query.lua "http://127.0.0.1:$port"
