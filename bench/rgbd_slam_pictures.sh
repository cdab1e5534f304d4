#!/usr/bin/env bash
# The textured room's slow loop (tests/testing/room_sim.h, written as a TUM folder by make_tum_sim)
# replayed into a fresh mapfused three times: at its true poses (pose_source client), by the server's
# RGB-D SLAM without loop closure, and with it (docs/rgbd-slam.md). For each: the ATE of the stored
# trajectory (`mapfuse eval ate --align none`), `mapfuse compare` against the true-pose map, the
# replay's wall time, and a top view of the map (`mapfuse render`).
# Usage: bash bench/rgbd_slam_pictures.sh [build-dir] [out-dir] [frames] [stride]
set -euo pipefail
cd "$(dirname "$0")/.."
build=${1:-build}
out=${2:-/tmp/rgbd-slam-pictures}
frames=${3:-220}
stride=${4:-3}
mkdir -p "$out"
tmp=$(mktemp -d)
trap 'kill $pid 2>/dev/null || true; wait $pid 2>/dev/null || true; rm -rf "$tmp"' EXIT
intrinsics=$("$build/bench/make_tum_sim" "$tmp/seq" --sequence slow --stride "$stride" --frames "$frames")
"$build/server/mapfused" --port 0 --port-file "$tmp/port" --db "$tmp/bench.db" --log-level warn 2>"$tmp/log" &
pid=$!
for _ in $(seq 100); do [ -s "$tmp/port" ] && break; sleep 0.1; done
server="http://127.0.0.1:$(cat "$tmp/port")"
cli=("$build/tools/mapfuse" --server "$server")
truth=""
printf '%-14s %10s %10s %8s  %s\n' run ate_rmse_m ate_max_m time_s compare
for run in truth odometry-only loop-closure; do
  id=$("${cli[@]}" maps create "room-$run" --resolution 0.05 2>/dev/null)
  extra=()
  case $run in
    truth) ;;
    odometry-only) extra=(--pose-source rgbd_slam --slam-options '{"loop_closure": false}') ;;
    loop-closure) extra=(--pose-source rgbd_slam) ;;
  esac
  start=$(date +%s.%N)
  # shellcheck disable=SC2086
  "${cli[@]}" replay tum "$tmp/seq" --map "$id" $intrinsics "${extra[@]}" --max-range 7 --fast --quiet >/dev/null 2>"$tmp/replay"
  end=$(date +%s.%N)
  sid=$(curl -s "$server/v1/maps/$id/sessions" | sed -E 's/.*"id":"([^"]+)".*/\1/')
  curl -s "$server/v1/maps/$id/sessions/$sid/trajectory?format=tum" >"$tmp/$run.tum"
  ate=$("${cli[@]}" eval ate "$tmp/seq/groundtruth.txt" "$tmp/$run.tum" --align none --json)
  rmse=$(sed -nE 's/.*"rmse": ([0-9.e-]+).*/\1/p' <<<"$(tr -d '\n' <<<"$ate")")
  max=$(sed -nE 's/.*"max": ([0-9.e-]+).*/\1/p' <<<"$(tr -d '\n' <<<"$ate")")
  cmp=""
  if [[ -z "$truth" ]]; then
    truth=$id
  else
    cmp=$("${cli[@]}" compare --map "$id" --reference "$truth" | tr '\n' ' ')
  fi
  printf '%-14s %10.4f %10.4f %8.2f  %s\n' "$run" "$rmse" "$max" "$(echo "$end - $start" | bc)" "$cmp"
  "${cli[@]}" render --map "$id" -o "$out/room-$run.png" --view top --z-min 0.1 --z-max 2.4 --width 900 --height 900 2>/dev/null
done
echo "pictures: $out/room-{truth,odometry-only,loop-closure}.png"
