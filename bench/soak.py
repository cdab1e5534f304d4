#!/usr/bin/python3
"""Soak test of mapfused (issue 9): robots streaming, query clients and viewers against a server
this script starts, for a bounded time, sampling the server's memory. Not run in CI.

    /usr/bin/python3 bench/soak.py --mapfused build/server/mapfused --duration-s 600

- 4 robots (--robots): one WebSocket session each (docs/protocol.md, `mapfuse.v1`), laser scans of
  a CARMEN log (../shared/data/carmen-corrected) with the log's corrected poses, sent at --robot-hz
  and looped; robot i streams into map i % --maps. Every frame must be acknowledged.
- 32 query clients (--queries): point, segment and ray queries, map and version listings, voxel and
  grid reads against random maps, each client pausing --query-pause-s between requests.
- 4 viewers (--viewers): the SSE feed GET /v1/maps/{id}/events, and for each `version` event a
  diff pull from the version they hold to the new one (docs/viewer.md).
- Every --sample-s seconds: the server's RSS (/proc/PID/statm) and a /metrics scrape.

Errors are counted (an unexpected status, a frame error or a missing ack, a dropped feed, an
exception); the summary prints the RSS curve and whether memory stayed flat: growth over the
second half of the run below --flat-mb (default 16 MiB). Exit status 0 if there were no errors
and memory was flat, 1 otherwise. Uses only Debian's python3-websockets and python3-requests.
"""
import argparse
import asyncio
import collections
import gzip
import json
import math
import os
import random
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time

import requests
import websockets

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_LOGS = ["intel", "aces", "csail", "freiburg-079", "seattle", "freiburg-101"]
PAGE = os.sysconf("SC_PAGE_SIZE")


class Stats:
    """Counters shared by every client thread."""

    def __init__(self):
        self.lock = threading.Lock()
        self.counts = collections.Counter()
        self.errors = collections.Counter()
        self.first_errors = []

    def count(self, what, n=1):
        with self.lock:
            self.counts[what] += n

    def error(self, what, detail):
        with self.lock:
            self.errors[what] += 1
            if len(self.first_errors) < 20:
                self.first_errors.append(f"{time.strftime('%H:%M:%S')} {what}: {detail}")


# ---- the server ------------------------------------------------------------------------------

def start_server(mapfused, workdir, extra):
    port_file = os.path.join(workdir, "port")
    log = open(os.path.join(workdir, "mapfused.log"), "wb")
    cmd = [mapfused, "--port", "0", "--port-file", port_file, "--db", os.path.join(workdir, "soak.db"),
           "--log-level", "warn"] + extra
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    deadline = time.time() + 30
    while time.time() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"mapfused exited with {proc.returncode}; see {log.name}")
        try:
            port = int(open(port_file).read())
            if requests.get(f"http://127.0.0.1:{port}/healthz", timeout=2).status_code == 200:
                return proc, port, cmd
        except (OSError, ValueError, requests.RequestException):
            pass
        time.sleep(0.1)
    proc.kill()
    raise SystemExit("mapfused did not come up in 30 s")


def rss_bytes(pid):
    with open(f"/proc/{pid}/statm") as f:
        return int(f.read().split()[1]) * PAGE


def scrape(base):
    """A few figures of /metrics: name{labels} -> value, summed over labels for *_total."""
    text = requests.get(base + "/metrics", timeout=10).text
    out = collections.Counter()
    for line in text.splitlines():
        if not line or line.startswith("#"):
            continue
        m = re.match(r"^([a-zA-Z_:][a-zA-Z0-9_:]*)(\{.*\})? (\S+)$", line)
        if m:
            out[m.group(1)] += float(m.group(3))
    return out


# ---- robots ----------------------------------------------------------------------------------

def load_carmen(path, max_scans):
    """[(ranges, x, y, theta)] of the FLASER lines (corrected poses)."""
    scans = []
    with gzip.open(path, "rt", errors="replace") as f:
        for line in f:
            if not line.startswith("FLASER"):
                continue
            fields = line.split()
            n = int(fields[1])
            ranges = [float(v) for v in fields[2:2 + n]]
            x, y, theta = (float(v) for v in fields[2 + n:5 + n])
            scans.append((ranges, x, y, theta))
            if len(scans) >= max_scans:
                break
    if not scans:
        raise SystemExit(f"{path}: no FLASER line")
    return scans


def laser_frame(seq, stamp_ns, ranges, x, y, theta, max_range_m):
    n = len(ranges)
    # CARMEN's front laser: n beams over 180 degrees, the first at -90 degrees.
    increment = math.pi / (n - 1)
    clipped = [r if 0 < r < max_range_m else 0.0 for r in ranges]  # beyond range: no return
    payload = struct.pack("<ffffI", -math.pi / 2, increment, 0.05, max_range_m, n) + struct.pack(f"<{n}f", *clipped)
    pose = struct.pack("<7d", x, y, 0.0, 0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2))
    header = b"MFS1" + struct.pack("<BBHQqII", 3, 1, 0, seq, stamp_ns, len(pose) + len(payload), 0)
    return header + pose + payload


async def robot(index, port, map_id, scans, args, stats, stop_at):
    hello = {"op": "hello", "protocol": 1, "robot": f"soak-robot-{index}", "pose_source": "client",
             "sensors": [{"id": 0, "type": "laser", "T_base_sensor": [0, 0, 0.3, 0, 0, 0, 1],
                          "max_range_m": args.max_range_m}],
             "commit": {"every_frames": args.commit_every, "every_s": 1.0},
             "queue": {"max_frames": 256}}
    url = f"ws://127.0.0.1:{port}/v1/maps/{map_id}/stream"
    period = 1.0 / args.robot_hz
    seq = 0
    pending = {}
    try:
        async with websockets.connect(url, subprotocols=["mapfuse.v1"], max_size=None,
                                      ping_interval=None) as ws:
            await ws.send(json.dumps(hello))
            welcome = json.loads(await ws.recv())
            if welcome.get("op") != "welcome":
                stats.error("robot_hello", welcome)
                return

            async def receive():
                async for message in ws:
                    if isinstance(message, bytes):
                        continue
                    m = json.loads(message)
                    op = m.get("op")
                    if op == "ack":
                        if pending.pop(m["seq"], None) is not None:
                            stats.count("frames_acked")
                    elif op == "error":
                        stats.error("robot_frame_error", m)
                        pending.pop(m.get("seq"), None)
                    elif op == "bye":
                        return

            receiver = asyncio.ensure_future(receive())
            next_send = time.monotonic()
            i = random.randrange(len(scans))
            while time.time() < stop_at and not receiver.done():
                ranges, x, y, theta = scans[i % len(scans)]
                i += 1
                seq += 1
                pending[seq] = time.monotonic()
                await ws.send(laser_frame(seq, int(time.time() * 1e9), ranges, x, y, theta, args.max_range_m))
                stats.count("frames_sent")
                next_send += period
                await asyncio.sleep(max(0.0, next_send - time.monotonic()))
            await ws.send(json.dumps({"op": "bye"}))
            try:
                await asyncio.wait_for(receiver, timeout=60)
            except asyncio.TimeoutError:
                stats.error("robot_bye_timeout", f"robot {index}")
    except Exception as e:  # noqa: BLE001 - every failure is an error of the soak
        stats.error("robot_connection", f"robot {index}: {e!r}")
    if pending:
        stats.error("robot_unacked", f"robot {index}: {len(pending)} frames never acknowledged")


def robots_thread(port, map_ids, logs, args, stats, stop_at):
    async def main():
        await asyncio.gather(*(robot(i, port, map_ids[i % len(map_ids)], logs[i % len(logs)], args, stats, stop_at)
                               for i in range(args.robots)))
    asyncio.run(main())


# ---- query clients ---------------------------------------------------------------------------

def query_client(index, base, map_ids, args, stats, stop_at):
    rng = random.Random(index)
    session = requests.Session()

    def check(r, what, ok=(200,)):
        stats.count("queries")
        if r.status_code not in ok:
            stats.error(f"query_{what}_{r.status_code}", r.text[:200])

    while time.time() < stop_at:
        map_id = rng.choice(map_ids)
        path = f"{base}/v1/maps/{map_id}"
        kind = rng.randrange(8)
        try:
            if kind <= 1:
                points = [[rng.uniform(-20, 20), rng.uniform(-20, 20), 0.3] for _ in range(rng.choice((1, 10, 100)))]
                check(session.post(path + "/query/points", json={"points": points}, timeout=60), "points")
            elif kind == 2:
                a = [rng.uniform(-20, 20), rng.uniform(-20, 20), 0.3]
                b = [rng.uniform(-20, 20), rng.uniform(-20, 20), 0.3]
                check(session.post(path + "/query/segments", json={"segments": [{"from": a, "to": b}]}, timeout=60),
                      "segments")
            elif kind == 3:
                angle = rng.uniform(0, 2 * math.pi)
                rays = [{"origin": [0, 0, 0.3], "direction": [math.cos(angle), math.sin(angle), 0], "max_range_m": 20}]
                check(session.post(path + "/query/rays", json={"rays": rays}, timeout=60), "rays")
            elif kind == 4:
                check(session.get(path, timeout=60), "map")
            elif kind == 5:
                r = session.get(path, timeout=60)
                check(r, "map")
                if r.status_code == 200:  # the last 20 versions (the whole list grows with the run)
                    version = r.json().get("version", 0)
                    check(session.get(f"{path}/versions?from={max(0, version - 20)}", timeout=60), "versions")
            elif kind == 6:
                check(session.get(path + "/voxels?bbox=-3,-3,0,3,3,1&limit=2000", timeout=60), "voxels")
            else:
                check(session.get(path + "/sessions", timeout=60), "sessions")
        except requests.RequestException as e:
            stats.error("query_exception", repr(e))
        time.sleep(args.query_pause_s)


# ---- viewers ---------------------------------------------------------------------------------

def viewer(index, base, map_id, stats, stop_at):
    """Follows the event feed and pulls each new version's diff, as the web viewer does."""
    held = 0
    diffs = requests.Session()
    while time.time() < stop_at:
        try:
            with requests.get(f"{base}/v1/maps/{map_id}/events", stream=True,
                              headers={"Accept": "text/event-stream"}, timeout=(10, 60)) as feed:
                if feed.status_code != 200:
                    stats.error(f"viewer_feed_{feed.status_code}", feed.text[:200])
                    time.sleep(1)
                    continue
                event, data = None, []
                for raw in feed.iter_lines(decode_unicode=True):
                    if time.time() >= stop_at:
                        return
                    if raw is None:
                        continue
                    if raw == "":
                        if event == "version" and data:
                            version = json.loads("\n".join(data)).get("version", 0)
                            if version > held:
                                r = diffs.get(f"{base}/v1/maps/{map_id}/diff?from={held}&to={version}", timeout=60)
                                stats.count("diffs")
                                if r.status_code != 200 or r.headers.get("X-Mapfuse-To") != str(version):
                                    stats.error(f"viewer_diff_{r.status_code}", r.text[:200])
                                else:
                                    stats.count("diff_bytes", len(r.content))
                                    held = version
                        event, data = None, []
                    elif raw.startswith("event:"):
                        event = raw[6:].strip()
                    elif raw.startswith("data:"):
                        data.append(raw[5:].lstrip())
                    stats.count("events_lines")
            if time.time() < stop_at:
                stats.error("viewer_feed_closed", f"viewer {index}: the server ended the feed")
        except requests.RequestException as e:
            if time.time() < stop_at:
                stats.error("viewer_exception", f"viewer {index}: {e!r}")
                time.sleep(1)


# ---- main ------------------------------------------------------------------------------------

def linear_slope(points):
    """Least-squares slope of (t, y)."""
    n = len(points)
    if n < 2:
        return 0.0
    mt = sum(t for t, _ in points) / n
    my = sum(y for _, y in points) / n
    den = sum((t - mt) ** 2 for t, _ in points)
    return sum((t - mt) * (y - my) for t, y in points) / den if den else 0.0


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mapfused", default=os.path.join(REPO, "build", "server", "mapfused"))
    p.add_argument("--data-dir", default=os.environ.get("MAPFUSE_DATA_DIR", os.path.join(REPO, "..", "shared", "data")))
    p.add_argument("--duration-s", type=float, default=600)
    p.add_argument("--robots", type=int, default=4)
    p.add_argument("--maps", type=int, default=2, help="robots share these maps round-robin")
    p.add_argument("--queries", type=int, default=32)
    p.add_argument("--viewers", type=int, default=4)
    p.add_argument("--robot-hz", type=float, default=5, help="laser scans per second per robot")
    p.add_argument("--commit-every", type=int, default=5, help="frames per version")
    p.add_argument("--max-range-m", type=float, default=30)
    p.add_argument("--resolution-m", type=float, default=0.1)
    p.add_argument("--query-pause-s", type=float, default=0.1)
    p.add_argument("--sample-s", type=float, default=5)
    p.add_argument("--flat-mb", type=float, default=16, help="allowed RSS growth over the second half")
    p.add_argument("--keep", action="store_true", help="keep the work directory (database, server log)")
    p.add_argument("server_args", nargs="*", help="extra mapfused arguments (after --)")
    args = p.parse_args()

    logs = []
    for name in DEFAULT_LOGS[:max(1, args.robots)]:
        logs.append(load_carmen(os.path.join(args.data_dir, "carmen-corrected", f"{name}-corrected.log.gz"), 2000))

    workdir = tempfile.mkdtemp(prefix="mapfuse-soak-")
    proc, port, cmd = start_server(os.path.abspath(args.mapfused), workdir, args.server_args)
    base = f"http://127.0.0.1:{port}"
    stats = Stats()
    try:
        map_ids = []
        for m in range(args.maps):
            r = requests.post(base + "/v1/maps", json={"name": f"soak-{m}", "resolution_m": args.resolution_m},
                              timeout=10)
            r.raise_for_status()
            map_ids.append(r.json()["id"])

        started = time.time()
        stop_at = started + args.duration_s
        threads = [threading.Thread(target=robots_thread, args=(port, map_ids, logs, args, stats, stop_at))]
        threads += [threading.Thread(target=query_client, args=(i, base, map_ids, args, stats, stop_at))
                    for i in range(args.queries)]
        threads += [threading.Thread(target=viewer, args=(i, base, map_ids[i % len(map_ids)], stats, stop_at))
                    for i in range(args.viewers)]
        for t in threads:
            t.daemon = True
            t.start()

        curve = []  # (t_s, rss_MiB, requests, frames fused)
        print(f"soak: {args.robots} robots at {args.robot_hz} Hz into {args.maps} maps, {args.queries} query "
              f"clients, {args.viewers} viewers, {args.duration_s:.0f} s; server pid {proc.pid} port {port}",
              flush=True)
        print(f"{'t_s':>6} {'rss_MiB':>8} {'requests':>9} {'fused':>7} {'errors':>6}", flush=True)
        while True:
            now = time.time()
            if proc.poll() is not None:
                stats.error("server_exited", f"mapfused exited with {proc.returncode}")
                break
            try:
                m = scrape(base)
            except requests.RequestException as e:
                stats.error("scrape", repr(e))
                m = collections.Counter()
            rss = rss_bytes(proc.pid) / 2**20
            curve.append((now - started, rss, m["mapfuse_http_requests_total"],
                          m["mapfuse_stream_frames_fused_total"]))
            print(f"{now - started:6.0f} {rss:8.1f} {m['mapfuse_http_requests_total']:9.0f} "
                  f"{m['mapfuse_stream_frames_fused_total']:7.0f} {sum(stats.errors.values()):6d}", flush=True)
            if now >= stop_at:
                break
            time.sleep(max(0.0, min(args.sample_s, stop_at - time.time())))
        for t in threads:
            t.join(timeout=90)
        final = scrape(base) if proc.poll() is None else collections.Counter()
        rss_end = rss_bytes(proc.pid) / 2**20 if proc.poll() is None else float("nan")
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                code = proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                code = "killed"
            if code not in (0, "0"):
                stats.error("server_exit", f"mapfused exited with {code} after SIGTERM")
        db_bytes = sum(os.path.getsize(os.path.join(workdir, f)) for f in os.listdir(workdir)
                       if f.startswith("soak.db"))
        if not args.keep:
            shutil.rmtree(workdir, ignore_errors=True)

    half = [(t, r) for t, r, _, _ in curve if t >= args.duration_s / 2]
    growth = (half[-1][1] - half[0][1]) if len(half) >= 2 else 0.0
    slope = linear_slope(half) * 60
    flat = abs(growth) <= args.flat_mb
    errors = sum(stats.errors.values())
    print("\nsummary")
    print(f"  command: {' '.join(cmd)}")
    print(f"  duration {args.duration_s:.0f} s; frames sent {stats.counts['frames_sent']}, acked "
          f"{stats.counts['frames_acked']}; queries {stats.counts['queries']}; diffs pulled "
          f"{stats.counts['diffs']} ({stats.counts['diff_bytes'] / 2**20:.1f} MiB)")
    print(f"  server: {final['mapfuse_http_requests_total']:.0f} HTTP requests, "
          f"{final['mapfuse_map_versions_total']:.0f} versions, database {db_bytes / 2**20:.1f} MiB")
    if curve:
        rss = [r for _, r, _, _ in curve]
        print(f"  RSS MiB: start {rss[0]:.1f}, min {min(rss):.1f}, max {max(rss):.1f}, end {rss_end:.1f}; "
              f"second half {growth:+.1f} MiB ({slope:+.2f} MiB/min) -> {'flat' if flat else 'NOT flat'}")
    print(f"  errors: {errors}" + (" " + dict(stats.errors).__repr__() if errors else ""))
    for line in stats.first_errors:
        print("    " + line)
    print(f"  load: {open('/proc/loadavg').read().strip()}")
    return 0 if errors == 0 and flat else 1


if __name__ == "__main__":
    sys.exit(main())
