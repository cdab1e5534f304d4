#!/usr/bin/env bash
# The BreezySLAM "Paris Mines" logs (../shared/data/breezyslam-mines: real wheel ticks, no ground
# truth) through a fresh mapfused, each log twice: pose_source odometry (the wheel odometry alone) and
# pose_source rbpf (the server's filter, docs/rbpf.md). Prints the mean occupancy entropy of the map's
# 5 cm grid (`mapfuse eval entropy`, values=percent; lower = crisper) and writes both grids as PNG.
# Usage: bash bench/mines_rbpf.sh [build-dir] [out-dir] [rbpf options JSON]
# The default options widen match_gate_sigma: this rover's wheel odometry errs by more than the
# default motion model's 8 sigma (docs/rbpf.md, "BreezySLAM mines"), so the default gate refuses most
# matches after 25 m.
set -euo pipefail
cd "$(dirname "$0")/.."
build=${1:-build}
out=${2:-/tmp/mines-rbpf}
options=${3:-'{"match_gate_sigma": 1000}'}
data=${MAPFUSE_DATA_DIR:-../shared/data}/breezyslam-mines
mkdir -p "$out"
tmp=$(mktemp -d)
trap 'kill $pid 2>/dev/null || true; wait $pid 2>/dev/null || true; rm -rf "$tmp"' EXIT
"$build/server/mapfused" --port 0 --port-file "$tmp/port" --db "$tmp/bench.db" --log-level warn 2>"$tmp/log" &
pid=$!
for _ in $(seq 100); do [ -s "$tmp/port" ] && break; sleep 0.1; done
server="http://127.0.0.1:$(cat "$tmp/port")"
cli=("$build/tools/mapfuse")
printf '%-5s %-9s %8s %10s %10s %9s %7s\n' log source entropy sum_bits known occupied time_s
for log in exp1 exp2; do
  for source in odometry rbpf; do
    id=$("${cli[@]}" maps create "$log-$source" --resolution 0.05 --server "$server" 2>/dev/null)
    extra=()
    [[ "$source" == rbpf ]] && extra=(--rbpf-options "$options")
    start=$(date +%s.%N)
    "${cli[@]}" replay breezy "$data/$log.dat" --map "$id" --zeros no-return --pose-source "$source" "${extra[@]}" \
      --fast --quiet --server "$server" >/dev/null 2>"$tmp/replay"
    end=$(date +%s.%N)
    line=$("${cli[@]}" eval entropy --map "$id" --server "$server")
    # "entropy E bits per known cell (S bits over K known cells, O occupied)"
    read -r e s k o < <(sed -E 's/entropy ([0-9.]+) bits per known cell \(([0-9]+) bits over ([0-9]+) known cells, ([0-9]+) occupied\)/\1 \2 \3 \4/' <<<"$line")
    printf '%-5s %-9s %8s %10s %10s %9s %7.2f\n' "$log" "$source" "$e" "$s" "$k" "$o" "$(echo "$end - $start" | bc)"
    "${cli[@]}" export grid-png --map "$id" -o "$out/mines-$log-$source.png" --server "$server" 2>/dev/null
  done
done
echo "grids: $out/mines-{exp1,exp2}-{odometry,rbpf}.png"
