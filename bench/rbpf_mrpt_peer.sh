#!/usr/bin/env bash
# Side by side on the same noisy input (issue 12, docs/rbpf.md "Side by side: MRPT rbpf-slam"): our RBPF
# (bench/rbpf_bench) and MRPT's rbpf-slam, per CARMEN corrected log and seed, 30 particles each, scored by
# one scorer (rbpf_bench --score-estimate: every consecutive pair + 1000 random pairs up to 25 m of path).
#
#   bench/rbpf_mrpt_peer.sh [LOG[:SEEDS] ...]     default: intel:1,2,3 aces:1,2,3 freiburg-079:1,2,3 csail:1,2,3
#   e.g. BUILD_DIR=build-h1 bench/rbpf_mrpt_peer.sh intel:1,2,3 aces:1,2,3 freiburg-079:1 csail:1,2,3
#
# Environment:
#   BUILD_DIR       mapfuse build tree with bench/rbpf_bench built (default build); the peer's converter is
#                   built in $BUILD_DIR/mrpt-peer (build*/ is gitignored), runs go to $BUILD_DIR/mrpt-peer/runs
#   PEER_DIR        the peer set-up (default ../shared/peers/mrpt beside the repo): carmen2sf.cpp,
#                   CMakeLists.txt, rbpf_optimal_proposal_30.ini, to_tum.py. Nothing of it enters the repo.
#   OURS_ONLY=1     re-run only our side (e.g. after a filter change); MRPT's results already in the run
#                   directories are kept and tabled
#   TABLE_ONLY=1    run nothing, print the table of what the run directories hold
#   MRPT_MEM_GB     address-space cap for rbpf-slam (default 4; a diverging run grows its particles' grids
#                   without bound: Intel seed 3 reached 15.5 GiB in 7 min). A normal run needs < 1 GiB
#   MRPT_TIMEOUT_S  wall-time cap for one rbpf-slam run (default 2400)
#   MAPFUSE_DATA_DIR as for rbpf_bench (default ../shared/data)
#
# The peer is a bench-only extra, not a dependency of mapfuse (not in the README's commands, tools/dev.sh or
# .ci/run). Install it once (Debian 12, MRPT 2.5.8):
#   apt-get install -y mrpt-apps libmrpt-obs-dev
#
# Per log and seed S:
#   1. rbpf_bench --logs LOG --seed S --write-noisy-log noisy.log: the scans with the noisy odometry our
#      filter is fed for seed S (rbpf::MakeNoisyOdometry, default level 5 % / 2 deg/m / 0.02 rad/rad / 2 %
#      bias) in both FLASER pose fields, and the reference (noisy.log.reference.tum).
#   2. ours: /usr/bin/time -v rbpf_bench --logs LOG --seed S --particles 30 (filter seed S).
#   3. MRPT: carmen2sf (PEER_DIR's converter, with one change made here on a copy: the beam spacing is
#      180 deg / n for even n and / (n-1) for odd n, as our CarmenLaserScan, instead of always 1 deg, so the
#      360- and 361-beam logs get 0.5 deg) with the README's motion model (0.08 0.02 0.0524 0.05 0.02 1.0);
#      /usr/bin/time -v rbpf-slam on PEER_DIR's rbpf_optimal_proposal_30.ini with only rawlog_file,
#      logOutput_dir and RANDOM_SEED=S changed (same ini for every log: every scan is an update);
#      to_tum.py turns most_likely_path.txt (the final best particle's path) into best.tum.
#   4. rbpf_bench --logs LOG --seed S --score-estimate best.tum: the same relations as ours.
# Wall, CPU (user + sys) and peak RSS are /usr/bin/time -v's for the whole process (reading the log
# included); `uptime` is recorded before each run. The table gives medians over the seeds run; a failed
# (diverged, killed) MRPT run counts as the worst error in the median, and the times are medians of the
# runs that finished.
set -euo pipefail

repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo_root"
BUILD_DIR="${BUILD_DIR:-build}"
PEER_DIR="${PEER_DIR:-$repo_root/../shared/peers/mrpt}"
MRPT_MEM_GB="${MRPT_MEM_GB:-4}"
MRPT_TIMEOUT_S="${MRPT_TIMEOUT_S:-2400}"
bench="$repo_root/$BUILD_DIR/bench/rbpf_bench"
peer_build="$repo_root/$BUILD_DIR/mrpt-peer"
runs="$peer_build/runs"
PARTICLES=30
MOTION_MODEL=(0.08 0.02 0.0524 0.05 0.02 1.0)  # carmen2sf a1 a2 a3 a4 minStdXY minStdPHI_deg (PEER_DIR README)

log() { printf 'rbpf_mrpt_peer: %s\n' "$*" >&2; }
die() { log "error: $*"; exit 1; }

specs=("$@")
# shellcheck disable=SC2054  # LOG:SEED,SEED,... is one element
((${#specs[@]})) || specs=(intel:1,2,3 aces:1,2,3 freiburg-079:1,2,3 csail:1,2,3)

build_converter() {
  local src="$peer_build/carmen2sf-src"
  mkdir -p "$src"
  cp "$PEER_DIR/CMakeLists.txt" "$PEER_DIR/carmen2sf.cpp" "$src/"
  chmod u+w "$src"/*
  # Beam geometry from the beam count (the original assumes 1 deg steps for any count).
  sed -i \
    -e 's|^\(\t*\)std::vector<float> r(n);|&\n\1const double step_deg = 180.0 / static_cast<double>(n % 2 == 0 ? n : n - 1);|' \
    -e 's|DEG2RAD(1.0 \* (n - 1))|DEG2RAD(step_deg * (n - 1))|' \
    -e 's|DEG2RAD(-90.0 + 0.5 \* (n - 1))|DEG2RAD(-90.0 + 0.5 * step_deg * (n - 1))|' "$src/carmen2sf.cpp"
  [[ "$(grep -c step_deg "$src/carmen2sf.cpp")" == 3 ]] || die "$PEER_DIR/carmen2sf.cpp changed: the beam patch did not apply"
  cmake -S "$src" -B "$peer_build/carmen2sf-build" -G Ninja -DCMAKE_BUILD_TYPE=Release >/dev/null
  ninja -C "$peer_build/carmen2sf-build" >/dev/null
}

run_one() {
  local name="$1" seed="$2" dir="$runs/$1-s$2"
  mkdir -p "$dir"
  "$bench" --logs "$name" --seed "$seed" --write-noisy-log "$dir/noisy.log" >/dev/null
  # The scorer on the reference itself (0 by construction) gives the odometry's error with its std.
  "$bench" --logs "$name" --seed "$seed" --score-estimate "$dir/noisy.log.reference.tum" | grep '^score' \
    >"$dir/reference-score.txt"

  log "$name seed $seed: ours ($(uptime | sed 's/.*load/load/'))"
  uptime >"$dir/ours.uptime"
  /usr/bin/time -v -o "$dir/ours.time" "$bench" --logs "$name" --seed "$seed" --particles "$PARTICLES" \
    >"$dir/ours.txt"
  # The commit of the tree; "+wt" when the filter (core/rbpf) has uncommitted changes in files older than
  # the binary (which it may then hold; files changed after the build cannot be in it).
  local f dirty=""
  while read -r f; do
    [[ -n "$f" && "$repo_root/$f" -ot "$bench" ]] && dirty="+wt"
  done < <(git -C "$repo_root" diff --name-only HEAD -- core/rbpf)
  echo "$(git -C "$repo_root" rev-parse --short HEAD)$dirty" >"$dir/ours.commit"

  [[ "${OURS_ONLY:-0}" == 1 ]] && return 0
  "$peer_build/carmen2sf-build/carmen2sf" "$dir/noisy.log" "$dir/in.rawlog" "${MOTION_MODEL[@]}" 2>"$dir/carmen2sf.txt"
  sed -e "s|^rawlog_file=.*|rawlog_file=$dir/in.rawlog|" -e "s|^logOutput_dir=.*|logOutput_dir=$dir/out|" \
    -e "s|^RANDOM_SEED=.*|RANDOM_SEED=$seed|" -e "s|^sampleSize=.*|sampleSize=$PARTICLES|" \
    "$PEER_DIR/rbpf_optimal_proposal_30.ini" >"$dir/mrpt.ini"
  rm -rf "$dir/out" "$dir/mrpt-score.txt"
  log "$name seed $seed: MRPT ($(uptime | sed 's/.*load/load/'))"
  uptime >"$dir/mrpt.uptime"
  local rc=0
  # rbpf-slam waits for a key press at the end unless stdin is closed.
  (ulimit -v $((MRPT_MEM_GB * 1024 * 1024)) && cd "$dir" &&
    /usr/bin/time -v -o mrpt.time timeout "$MRPT_TIMEOUT_S" rbpf-slam mrpt.ini </dev/null >mrpt.txt 2>&1) || rc=$?
  echo "$rc" >"$dir/mrpt.rc"
  if ((rc != 0)) || [[ ! -s "$dir/out/most_likely_path.txt" ]]; then
    # The last step reached and the particles' spread then (a diverged filter shows STDs of metres).
    { grep 'STEP' "$dir/mrpt.txt" | tail -1 | sed 's/.*STEP/step/; s/ -*$//'
      grep 'STDs:' "$dir/mrpt.txt" | tail -1 | sed 's/.*STDs:/, spread/'; } | tr -d '\n' >"$dir/mrpt.failure"
    log "$name seed $seed: rbpf-slam failed (exit $rc, $(cat "$dir/mrpt.failure"); see $dir/mrpt.txt)"
    return 0
  fi
  python3 "$PEER_DIR/to_tum.py" "$dir/out" "$dir/noisy.log.reference.tum" >/dev/null
  "$bench" --logs "$name" --seed "$seed" --score-estimate "$dir/out/best.tum" | grep '^score' >"$dir/mrpt-score.txt"
  "$bench" --logs "$name" --seed "$seed" --score-estimate "$dir/out/mean.tum" | grep '^score' >"$dir/mrpt-mean-score.txt"
}

table() {
  python3 - "$runs" "${specs[@]}" <<'EOF'
import os, re, statistics, sys
runs = sys.argv[1]
def fields(path):  # /usr/bin/time -v -> wall, cpu, rss MiB
    t = open(path).read()
    w = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): (\S+)", t).group(1).split(":")
    wall = 0.0
    for p in w: wall = wall * 60 + float(p)
    cpu = float(re.search(r"User time \(seconds\): (\S+)", t).group(1)) + float(re.search(r"System time \(seconds\): (\S+)", t).group(1))
    rss = float(re.search(r"Maximum resident set size \(kbytes\): (\d+)", t).group(1)) / 1024
    return wall, cpu, rss
def load(path):
    return float(re.search(r"load average: ([\d.]+)", open(path).read()).group(1)) if os.path.exists(path) else float("nan")
def score(path):
    if not os.path.exists(path) or not open(path).read().strip(): return None
    v = open(path).read().split()
    return {v[i]: v[i + 1] for i in range(0, len(v) - 1, 2)}
def med(xs):
    xs = [x for x in xs if x is not None]
    return statistics.median_low(xs) if xs else None
rows = []
print("per run: err = mean translational relation error +- population std (m), rot = mean rotational (rad), "
      "C = consecutive pairs only; wall / CPU (user+sys) s / peak RSS MiB of the whole process; load = uptime 1-min before")
print(f"{'log':13} {'seed':>4} | {'odom':>6} {'odomC':>6} | {'ours err':>13} {'rot':>6} {'C':>6} {'wall':>6} {'cpu':>6} {'rss':>6} {'load':>4} {'commit':>8} | "
      f"{'MRPT err':>13} {'rot':>6} {'C':>6} {'mean-pose':>9} {'wall':>6} {'cpu':>6} {'rss':>6} {'load':>4}")
for spec in sys.argv[2:]:
    name, _, seeds = spec.partition(":")
    per = []
    for seed in (seeds or "1,2,3").split(","):
        d = f"{runs}/{name}-s{seed}"
        if not os.path.exists(f"{d}/ours.txt"): continue
        m = [l for l in open(f"{d}/ours.txt") if l.startswith(name) and l.split()[1] == seed]
        if not m: continue
        tok = m[0].split()  # log seed scans upd time_s upd/cpu_s odom_t ours_t+-std odom_r ours_r odomC oursC ...
        et, es = map(float, tok[7].split("+-"))
        r = {"seed": seed, "scans": tok[2], "odom": float(tok[6]), "odomC": float(tok[10]), "ours": et, "ours_std": es,
             "ours_rot": float(tok[9]), "oursC": float(tok[11]), "ours_time": fields(f"{d}/ours.time"),
             "ours_load": load(f"{d}/ours.uptime"), "commit": open(f"{d}/ours.commit").read().strip(),
             "mrpt": None}
        s = score(f"{d}/mrpt-score.txt")
        ref = score(f"{d}/reference-score.txt") or s
        if ref:
            assert float(ref["est_t_m"]) == 0 or ref is s, d
            r["odom_std"] = float(ref["odom_t_std"])
        if s:
            sm = score(f"{d}/mrpt-mean-score.txt")
            assert abs(float(s["odom_t_m"]) - r["odom"]) < 6e-4, (d, s["odom_t_m"], r["odom"])  # one relation set
            r.update(mrpt=float(s["est_t_m"]), mrpt_std=float(s["est_t_std"]), mrpt_rot=float(s["est_r_rad"]),
                     mrptC=float(s["estC_m"]), mrpt_mean=float(sm["est_t_m"]) if sm else float("nan"),
                     mrpt_time=fields(f"{d}/mrpt.time"), mrpt_load=load(f"{d}/mrpt.uptime"))
        elif os.path.exists(f"{d}/mrpt.rc"):
            r["mrpt_failed"] = open(f"{d}/mrpt.rc").read().strip()
            if os.path.exists(f"{d}/mrpt.failure"): r["mrpt_failed"] += ", " + open(f"{d}/mrpt.failure").read().strip()
            if os.path.exists(f"{d}/mrpt.time"): r["mrpt_failed"] += ", %.0f s wall, %.0f MiB" % (fields(f"{d}/mrpt.time")[0], fields(f"{d}/mrpt.time")[2])
        per.append(r)
        mp = (f"{r['mrpt']:6.3f}+-{r['mrpt_std']:5.3f} {r['mrpt_rot']:6.3f} {r['mrptC']:6.3f} {r['mrpt_mean']:9.3f} "
              f"{r['mrpt_time'][0]:6.1f} {r['mrpt_time'][1]:6.1f} {r['mrpt_time'][2]:6.0f} {r['mrpt_load']:4.1f}"
              if r["mrpt"] is not None else ("failed, exit " + r["mrpt_failed"] if "mrpt_failed" in r else "not run"))
        print(f"{name:13} {seed:>4} | {r['odom']:6.3f} {r['odomC']:6.3f} | {r['ours']:6.3f}+-{r['ours_std']:5.3f} "
              f"{r['ours_rot']:6.3f} {r['oursC']:6.3f} {r['ours_time'][0]:6.1f} {r['ours_time'][1]:6.1f} "
              f"{r['ours_time'][2]:6.0f} {r['ours_load']:4.1f} {r['commit']:>8} | {mp}")
    if per: rows.append((name, per))
print()
print("medians over the seeds (± = population std over the relations of the median run; a failed MRPT run counts "
      "as the worst error); wall, CPU (user + sys), peak RSS: medians of the runs that finished; load = 1-min load "
      "average before each run")
print("| log (scans, beams) | | relation error (m) | odometry / it | wall | CPU | peak RSS | runs | load |")
print("|---|---|---|---|---|---|---|---|---|")
for name, per in rows:
    def mid(key):  # the median run by `key`; a run without it (failed) sorts last
        xs = sorted((r[key] if r.get(key) is not None else float("inf"), i) for i, r in enumerate(per))
        r = per[xs[(len(xs) - 1) // 2][1]]
        return r if r.get(key) is not None else None
    t = lambda k, i: med([r[k][i] for r in per if r.get(k)])
    span = lambda xs: f"{min(xs):.1f}–{max(xs):.1f}" if xs else ""
    od, o = mid("odom"), mid("ours")
    nm = sum(1 for r in per if r.get("mrpt") is not None)
    nf = sum(1 for r in per if "mrpt_failed" in r)
    m = mid("mrpt") if nm + nf else None
    d0 = f"{runs}/{name}-s{per[0]['seed']}"
    beams = open(f"{d0}/noisy.log").read().split("FLASER ", 1)[1].split()[0]
    ods = f" ± {od['odom_std']:.3f}" if "odom_std" in od else ""
    print(f"| {name} ({per[0]['scans']}, {beams}) | noisy odometry | {od['odom']:.3f}{ods} | | | | | {len(per)} | |")
    print(f"| | **ours** | **{o['ours']:.3f} ± {o['ours_std']:.3f}** | {od['odom'] / o['ours']:.1f}× | "
          f"{t('ours_time', 0):.1f} s | {t('ours_time', 1):.1f} s | {t('ours_time', 2):.0f} MiB | {len(per)} | "
          f"{span([r['ours_load'] for r in per])} |")
    if nm + nf:
        err = f"{m['mrpt']:.3f} ± {m['mrpt_std']:.3f} | {od['odom'] / m['mrpt']:.1f}×" if m else "failed |"
        tm = (f"{t('mrpt_time', 0):.1f} s | {t('mrpt_time', 1):.1f} s | {t('mrpt_time', 2):.0f} MiB" if nm
              else "| |")
        print(f"| | MRPT rbpf-slam | {err} | {tm} | {nm + nf}" + (f", {nf} failed" if nf else "") +
              f" | {span([r['mrpt_load'] for r in per if r.get('mrpt') is not None])} |")
EOF
}

if [[ "${TABLE_ONLY:-0}" != 1 ]]; then
  [[ -x "$bench" ]] || die "$bench not built (ninja -C $BUILD_DIR rbpf_bench)"
  if [[ "${OURS_ONLY:-0}" != 1 ]]; then
    command -v rbpf-slam >/dev/null || die "rbpf-slam missing: apt-get install -y mrpt-apps libmrpt-obs-dev"
    build_converter
  fi
  log "start $(date -u +%FT%TZ), $(uptime)"
  for spec in "${specs[@]}"; do
    name="${spec%%:*}"
    seeds="1,2,3"
    [[ "$spec" == *:* ]] && seeds="${spec#*:}"
    for seed in ${seeds//,/ }; do run_one "$name" "$seed"; done
  done
  log "end $(date -u +%FT%TZ), $(uptime)"
fi
table
