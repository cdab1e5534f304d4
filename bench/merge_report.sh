#!/usr/bin/env bash
# The evidence of docs/merging.md: the strategy table and a PNG render of each result.
#   bash bench/merge_report.sh [build_dir=build] [resolution_m=0.05] [out_dir=docs/merging]
# Runs build/bench/merge_report (the table, on stdout; the maps as .bt), then starts a mapfused on a
# temporary database, imports each map and draws it with `mapfuse render` (z <= 2.45 m: under the
# ceiling, so the inside shows).
set -euo pipefail
build="${1:-build}"
res="${2:-0.05}"
out="${3:-docs/merging}"
work="$(mktemp -d)"
trap 'kill "${server_pid:-}" 2>/dev/null || true; rm -rf "$work"' EXIT
mkdir -p "$out"

"$build/bench/merge_report" "$res" "$work/bt" | tee "$work/table.md"
grep -v '\.bt files in' "$work/table.md" >"$out/table.md"

"$build/server/mapfused" --host 127.0.0.1 --port 0 --port-file "$work/port" --db "$work/db.sqlite" \
  --log-level warn &
server_pid=$!
for _ in $(seq 100); do [[ -s "$work/port" ]] && break; sleep 0.1; done
url="http://127.0.0.1:$(cat "$work/port")"
for bt in "$work"/bt/*.bt; do
  name="$(basename "$bt" .bt)"
  id="$(curl -sf -XPOST "$url/v1/maps" -H 'Content-Type: application/json' \
    -d "{\"name\":\"$name\",\"resolution_m\":$res}" | python3 -c 'import json,sys; print(json.load(sys.stdin)["id"])')"
  curl -sf -XPOST "$url/v1/maps/$id/octomap" -H 'Content-Type: application/octet-stream' \
    --data-binary @"$bt" >/dev/null
  "$build/tools/mapfuse" --server "$url" render --map "$id" -o "$out/$name.png" --z-min 0 --z-max 2.45 \
    --width 800 --height 600
done
echo "renders in $out"
