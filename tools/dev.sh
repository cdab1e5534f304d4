#!/usr/bin/env bash
# Developer entry point: install what is missing, build, run or test.
#   bash tools/dev.sh deps                 install missing packages only
#   bash tools/dev.sh build                install + configure + build (Release, build/; web/node_modules)
#   bash tools/dev.sh run [mapfused args]  build, then start mapfused on 127.0.0.1:8080 (db: ./mapfuse.db)
#                                          serving the web viewer (web/) at http://127.0.0.1:8080/
#   bash tools/dev.sh test                 install test packages too, build, run ctest (viewer tests
#                                          in headless Chromium included)
# Environment: MAPFUSE_DATA_DIR (datasets for the tests, default ../shared/data beside the repo),
# CCACHE_DIR (default $HOME/.cache/ccache).
set -euo pipefail

# Debian 12 packages. Later issues append here.
RUN_PACKAGES=(
  liboctomap-dev libpcl-dev libboost-dev libboost-program-options-dev nlohmann-json3-dev
  libeigen3-dev libopencv-dev libopencv-contrib-dev libzstd-dev libsqlite3-dev libgtest-dev
  libceres-dev ninja-build ccache cmake g++ pkg-config octomap-tools
  zlib1g-dev  # tools/: the CLI reads gzip-compressed CARMEN logs
  libssl-dev  # api/: API token hashes (SHA-256) and secrets (RAND_bytes) via libcrypto; server/: HTTPS and WSS
  prometheus-cpp-dev  # api/: GET /metrics (core library and TextSerializer only; no civetweb exposer)
  libjemalloc-dev  # server/: mapfused's allocator (octree nodes without glibc's per-chunk padding)
)
TEST_PACKAGES=(
  wrk  # bench/ load tests
  chromium  # tests/web: the viewer in headless Chromium (playwright-core drives /usr/bin/chromium)
  clang-14  # tests/fuzz: the libFuzzer targets are built with clang (ctest fuzz_smoke runs tests/fuzz/run.sh)
  libfuzzer-14-dev  # tests/fuzz: libFuzzer for clang-14 (-fsanitize=fuzzer)
  python3-websockets  # bench/soak.py: the robots' WebSocket sessions (soak test, not in CI)
  python3-requests  # bench/soak.py: query clients, event feeds and /metrics scrapes (not in CI)
  openssl  # tests/e2e/transport_test: makes a self-signed certificate at test time (openssl req -x509)
)
# The viewer's npm packages (web/package-lock.json) need Node.js and npm, for run and test. The
# machines may have them from another source than Debian's packages (NodeSource's nodejs brings its
# own npm and conflicts with Debian's): install only what is missing as a command.
VIEWER_COMMANDS=(node:nodejs npm:npm)

BUILD_DIR=build
JOBS=2                 # the dev and CI machines have 2 cores
TEST_TIMEOUT_S=1800    # default per-test timeout; tests that set TIMEOUT keep theirs

repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo_root"

log() { printf 'dev.sh: %s\n' "$*" >&2; }
die() { log "error: $*"; exit 1; }

# Installs the given packages that are not installed yet; no apt call when all are present.
install_missing() {
  local missing=() pkg
  for pkg in "$@"; do
    if [[ "$(dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null || true)" != "install ok installed" ]]; then
      missing+=("$pkg")
    fi
  done
  if ((${#missing[@]} == 0)); then
    return 0
  fi

  local sudo=()
  if ((EUID != 0)); then
    command -v sudo >/dev/null 2>&1 ||
      die "not root and sudo is not available; install as root: apt-get install -y ${missing[*]}"
    sudo=(sudo)
  fi
  log "installing: ${missing[*]}"
  "${sudo[@]}" apt-get update
  "${sudo[@]}" env DEBIAN_FRONTEND=noninteractive \
    apt-get install -y --no-install-recommends "${missing[@]}"
}

# Shares one cache between clones: paths under the repo root are hashed relative to it.
setup_ccache() {
  export CCACHE_DIR="${CCACHE_DIR:-$HOME/.cache/ccache}"
  export CCACHE_BASEDIR="$repo_root"
  export CCACHE_NOHASHDIR=true
  mkdir -p "$CCACHE_DIR"
  # Set the size once; a max_size the user chose later is kept.
  if ! grep -qs '^[[:space:]]*max_size' "$CCACHE_DIR/ccache.conf"; then
    ccache -M 5G >/dev/null
  fi
  # Per-build hit counts without zeroing the shared counters.
  export CCACHE_STATSLOG="$repo_root/$BUILD_DIR/ccache-stats.log"
}

build() {
  setup_ccache
  if [[ ! -f "$BUILD_DIR/CMakeCache.txt" || ! -f "$BUILD_DIR/build.ninja" ]]; then
    cmake -S . -B "$BUILD_DIR" -G Ninja -DCMAKE_BUILD_TYPE=Release
  fi
  # Later runs: ninja re-runs cmake itself when a CMakeLists.txt changed.
  : >"$CCACHE_STATSLOG"
  local status=0
  cmake --build "$BUILD_DIR" -j"$JOBS" || status=$?

  local hits="0 (nothing compiled)" size
  # ccache 4.7 segfaults on --show-log-stats with an empty log, so only ask when something compiled.
  if [[ -s "$CCACHE_STATSLOG" ]]; then
    hits="$(ccache --show-log-stats 2>/dev/null | sed -n '/^ *Hits:/{s/^ *Hits: *//p;q}' || true)"
  fi
  size="$(ccache -s 2>/dev/null | sed -n '/Cache size/{s/^.*: *//; s/ *(.*)//p;q}' || true)"
  log "ccache: hits ${hits:-?} this build; cache ${size:-?} GB"
  if ((status != 0)); then
    log "error: build failed (exit $status)"
    exit "$status"
  fi
}

# Node.js and npm if missing, then web/node_modules from the lock file (npm ci), skipped when it was
# installed from this very lock file already.
viewer_deps() {
  local entry missing=()
  for entry in "${VIEWER_COMMANDS[@]}"; do
    command -v "${entry%%:*}" >/dev/null 2>&1 || missing+=("${entry#*:}")
  done
  if ((${#missing[@]})); then install_missing "${missing[@]}"; fi
  local stamp=web/node_modules/.mapfuse-lock.sha256 sum
  sum="$(sha256sum web/package-lock.json | cut -d' ' -f1)"
  if [[ -f "$stamp" && "$(cat "$stamp")" == "$sum" ]]; then
    return 0
  fi
  log "installing the viewer's npm packages (npm ci in web/)"
  (cd web && npm ci --no-audit --no-fund)
  printf '%s\n' "$sum" >"$stamp"
}

usage() {
  sed -n '2,11p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//' >&2
  exit 2
}

cmd="${1:-}"
if (($#)); then shift; fi
case "$cmd" in
  deps)
    install_missing "${RUN_PACKAGES[@]}"
    ;;
  build)
    install_missing "${RUN_PACKAGES[@]}"
    viewer_deps
    build
    ;;
  run)
    install_missing "${RUN_PACKAGES[@]}"
    viewer_deps
    build
    exec "$BUILD_DIR/server/mapfused" --host 127.0.0.1 --port 8080 --db mapfuse.db --web-root "$repo_root/web" "$@"
    ;;
  test)
    install_missing "${RUN_PACKAGES[@]}" "${TEST_PACKAGES[@]}"
    viewer_deps
    build
    log "data dir: ${MAPFUSE_DATA_DIR:-../shared/data (default)}"
    # --no-tests=error: a build that registers no tests must not pass CI.
    exec ctest --test-dir "$BUILD_DIR" --output-on-failure -j"$JOBS" \
      --timeout "$TEST_TIMEOUT_S" --no-tests=error
    ;;
  *)
    usage
    ;;
esac
