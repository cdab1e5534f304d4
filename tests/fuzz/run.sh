#!/usr/bin/env bash
# Builds the libFuzzer targets (clang-14, ASan + UBSan) in build-fuzz/ and runs each over its seed
# corpus; exits non-zero on any finding (crash, sanitizer report, broken invariant, timeout, OOM).
#   tests/fuzz/run.sh [SECONDS]      each target for SECONDS (default 20; what CI runs)
#   tests/fuzz/run.sh --runs N       each target for N inputs (e.g. --runs 10000000)
#   tests/fuzz/run.sh ... -- T1 T2   only these targets (names without _fuzz)
# Environment: MAPFUSE_DATA_DIR (datasets for generated seeds, default ../shared/data beside the
# repo), MAPFUSE_FUZZ_BUILD_DIR (default build-fuzz), MAPFUSE_FUZZ_JOBS (targets run at once,
# default 2), CCACHE_DIR. Exit 77 (ctest: skipped) when clang-14 or libFuzzer is missing.
# Corpora: tests/fuzz/corpus/<target>/ (checked in, small), the generated seeds in
# BUILD/seeds/<target>/, regressions in tests/fuzz/regressions/<target>/ (each replayed first), and
# the inputs libFuzzer finds in BUILD/corpus/<target>/ (kept between local runs). Findings are
# saved as BUILD/findings/<target>-crash-*; each target's log is BUILD/logs/<target>.log.
set -euo pipefail

repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
fuzz_dir="$repo_root/tests/fuzz"
build_dir="${MAPFUSE_FUZZ_BUILD_DIR:-$repo_root/build-fuzz}"
data_dir="${MAPFUSE_DATA_DIR:-$repo_root/../shared/data}"
jobs="${MAPFUSE_FUZZ_JOBS:-2}"

ALL_TARGETS=(octomap change_set recorded_scan stored_blob mesh cloud stream_frame hello api tools_readers)
# Per target: the largest input mutated (bytes). Replayed regressions and seeds may be larger.
# Per target: extra libFuzzer flags. api: entropic scheduling's bookkeeping over its ~25 000
# features took half the time (1-3 execs/s instead of ~200).
declare -A EXTRA=([api]="-entropic=0")
declare -A MAX_LEN=([octomap]=8192 [change_set]=4096 [recorded_scan]=4096 [stored_blob]=4096 [mesh]=8192
                    [cloud]=8192 [stream_frame]=8192 [hello]=4096 [api]=8192 [tools_readers]=8192)

log() { printf 'fuzz: %s\n' "$*" >&2; }

seconds=20
runs=""
targets=()
while (($#)); do
  case "$1" in
    --runs) runs="$2"; shift 2 ;;
    --) shift; targets=("$@"); break ;;
    -h|--help) sed -n '2,13p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//' >&2; exit 2 ;;
    *) seconds="$1"; shift ;;
  esac
done
((${#targets[@]})) || targets=("${ALL_TARGETS[@]}")

# clang-14 with libFuzzer (Debian: clang-14, libfuzzer-14-dev; tools/dev.sh test installs them).
if ! command -v clang++-14 >/dev/null 2>&1 || ! command -v clang-14 >/dev/null 2>&1; then
  log "SKIPPED: clang-14 not found (apt-get install clang-14 libfuzzer-14-dev, or bash tools/dev.sh test)"
  exit 77
fi
probe_dir="$(mktemp -d)"
trap 'rm -rf "$probe_dir"' EXIT
printf 'extern "C" int LLVMFuzzerTestOneInput(const unsigned char*, unsigned long) { return 0; }\n' >"$probe_dir/p.cpp"
if ! clang++-14 -fsanitize=fuzzer "$probe_dir/p.cpp" -o "$probe_dir/p" >/dev/null 2>&1; then
  log "SKIPPED: clang++-14 cannot link libFuzzer (apt-get install libfuzzer-14-dev, or bash tools/dev.sh test)"
  exit 77
fi

export CCACHE_DIR="${CCACHE_DIR:-$HOME/.cache/ccache}" CCACHE_BASEDIR="$repo_root" CCACHE_NOHASHDIR=true
if [[ ! -f "$build_dir/build.ninja" ]]; then
  mkdir -p "$build_dir"
  CC=clang-14 CXX=clang++-14 cmake -S "$repo_root" -B "$build_dir" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
    -DMAPFUSE_FUZZ=ON >"$build_dir/configure.log" 2>&1 || { cat "$build_dir/configure.log" >&2; exit 1; }
fi
build_targets=(make_seeds)
for t in "${targets[@]}"; do build_targets+=("${t}_fuzz"); done
log "building ${build_targets[*]} in $build_dir"
cmake --build "$build_dir" -j2 --target "${build_targets[@]}"

seeds="$build_dir/seeds"
rm -rf "$seeds"
"$build_dir/tests/fuzz/make_seeds" "$seeds" "$data_dir"
mkdir -p "$build_dir/findings" "$build_dir/logs"

# ASan: leaks are findings too; UBSan reports abort (the flags also say so: -fno-sanitize-recover).
export ASAN_OPTIONS="${ASAN_OPTIONS:-detect_leaks=1:allocator_may_return_null=0:abort_on_error=0}"
export UBSAN_OPTIONS="${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}"

run_target() {
  local t="$1" bin="$build_dir/tests/fuzz/${1}_fuzz" logf="$build_dir/logs/$1.log"
  local work="$build_dir/corpus/$t" dirs=() status=0
  mkdir -p "$work"
  for d in "$fuzz_dir/corpus/$t" "$seeds/$t" "$fuzz_dir/regressions/$t"; do
    [[ -d "$d" ]] && dirs+=("$d")
  done
  local common=(-timeout=25 -rss_limit_mb=3072 -malloc_limit_mb=2048 -print_final_stats=1
                "-artifact_prefix=$build_dir/findings/$t-")
  {
    # 1. Every seed and regression once, whole (fuzzing truncates inputs to max_len).
    local files=()
    for d in "${dirs[@]}"; do
      while IFS= read -r -d '' f; do files+=("$f"); done < <(find "$d" -type f ! -name '.*' -print0)
    done
    echo "== replay of ${#files[@]} seeds and regressions"
    if ((${#files[@]})); then "$bin" "${common[@]}" -runs=1 "${files[@]}" || status=$?; fi
    # 2. Fuzzing.
    if ((status == 0)); then
      local budget=(-max_total_time="$seconds")
      [[ -n "$runs" ]] && budget=(-runs="$runs")
      echo "== fuzzing (${budget[*]})"
      # shellcheck disable=SC2086 # EXTRA holds separate flags
      "$bin" "${common[@]}" "${budget[@]}" ${EXTRA[$t]:-} -max_len="${MAX_LEN[$t]:-4096}" "$work" "${dirs[@]}" || status=$?
    fi
    echo "== exit $status"
  } >"$logf" 2>&1
  return "$status"
}

summary() {
  local t="$1" logf="$build_dir/logs/$1.log" execs rate
  execs="$(sed -n 's/^stat::number_of_executed_units: *//p' "$logf" | tail -1)"
  rate="$(sed -n 's/^stat::average_exec_per_sec: *//p' "$logf" | tail -1)"
  printf '%-14s %s  executions %s (%s/s)\n' "$t" "$2" "${execs:-?}" "${rate:-?}"
}

failed=()
pids=()
names=()
wait_one() {
  local pid="${pids[0]}" name="${names[0]}"
  if wait "$pid"; then summary "$name" ok; else summary "$name" FINDING; failed+=("$name"); fi
  pids=("${pids[@]:1}")
  names=("${names[@]:1}")
}
for t in "${targets[@]}"; do
  [[ -x "$build_dir/tests/fuzz/${t}_fuzz" ]] || { log "no target $t"; exit 2; }
  while ((${#pids[@]} >= jobs)); do wait_one; done
  run_target "$t" &
  pids+=("$!")
  names+=("$t")
done
while ((${#pids[@]})); do wait_one; done

if ((${#failed[@]})); then
  for t in "${failed[@]}"; do
    log "finding in $t: see $build_dir/logs/$t.log"
    grep -m3 -E 'ERROR: |runtime error|fuzz invariant broken|Test unit written' "$build_dir/logs/$t.log" >&2 || true
  done
  exit 1
fi
log "no findings (${#targets[@]} targets)"
