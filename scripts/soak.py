#!/usr/bin/env python3
"""Soak: node and bridge at once under Azure-Kinect-size organized clouds, for minutes.

    source scripts/env.sh
    .venv/bin/python scripts/soak.py [--minutes 10] [--rate 30] [--width 640 --height 576] [--json out.json]

Starts `target/release/pdfactor node --params config/sim.yaml` (the shipped policy) and
`pdfactor bridge --params config/sim_bridge.yaml` on a free ROS domain, then publishes from
rclpy: organized x,y,z,rgb clouds of the table scene (ros_harness.scene_arrays, re-stamped each
time) at --rate on /points, joint states at HOME at 125 Hz, and one instruction. Nothing moves
the arm (no controller), so the node decides, the bridge plans and sends, stops on
path_tolerance (the arm never follows) and the node retries; when an episode ends
(trigger.max_keyframes) the instruction is sent again: both processes work the whole time.

Prints (and writes with --json): clouds published and the achieved rate; RSS of node and bridge
one minute in and at the end (drift in %); node decision latency (latency_total_ms of its
action_published/rejected statuses) p50/p99; the node's decisions, i.e. clouds used (the rest
are dropped by design: the node keeps only the newest cloud); the largest cloud age a status
reported (a stall shows as a growing age); status rates of node and bridge.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BINARY = ROOT / "target" / "release" / "pdfactor"


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=30.0, help="cloud rate (Hz)")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=576)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)

    import rclpy
    from pdfactor_msgs.msg import PolicyStatus
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    import ros_harness as rh

    domain = rh.free_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    logs = ROOT / "build" / "soak"
    logs.mkdir(parents=True, exist_ok=True)
    procs = {
        name: subprocess.Popen([str(BINARY), cmd, "--params", str(ROOT / "config" / params)], cwd=ROOT, env=env,
                               stdout=open(logs / f"{name}.log", "wb"), stderr=subprocess.STDOUT)
        for name, cmd, params in (("node", "node", "sim.yaml"), ("bridge", "bridge", "sim_bridge.yaml"))
    }
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    h = rh.HarnessNode("soak", context=ctx)
    lock = threading.Lock()
    node_statuses: list[tuple[float, PolicyStatus]] = []
    bridge_statuses: list[float] = []
    rel = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=100)

    def on_node(m):
        with lock:
            node_statuses.append((time.monotonic(), m))

    def on_bridge(_m):
        with lock:
            bridge_statuses.append(time.monotonic())

    h.node.create_subscription(PolicyStatus, "/pdfactor/status", on_node, rel)
    h.node.create_subscription(String, "/pdfactor/bridge_status", on_bridge, rel)
    cloud = rh.make_cloud(width=a.width, height=a.height)
    h.pubs.start_joint_states(125.0)
    published = 0
    stop = threading.Event()

    def clouds():
        nonlocal published
        period, nxt = 1.0 / a.rate, time.monotonic()
        while not stop.is_set():
            cloud.header.stamp = h.pubs.now()
            h.pubs.cloud.publish(cloud)
            published += 1
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))

    try:
        time.sleep(3.0)
        for name, p in procs.items():
            if p.poll() is not None:
                raise SystemExit(f"{name} exited: see {logs / (name + '.log')}")
        h.wait_for_subscribers(h.pubs.instruction, 1, timeout=30)
        h.pubs.publish_instruction("pick up the red block and put it in the bowl")
        t0 = time.monotonic()
        threading.Thread(target=clouds, daemon=True).start()
        end = t0 + 60.0 * a.minutes
        rss_start = None
        episodes = 1
        while time.monotonic() < end:
            time.sleep(1.0)
            # An episode ends after trigger.max_keyframes actions: start the next one.
            with lock:
                last = node_statuses[-1][1] if node_statuses else None
            if last is not None and last.state_name == "idle" and "ended" in last.reason:
                h.pubs.publish_instruction("pick up the red block and put it in the bowl")
                episodes += 1
                time.sleep(0.5)
            for name, p in procs.items():
                if p.poll() is not None:
                    raise SystemExit(f"{name} exited with {p.returncode}: see {logs / (name + '.log')}")
            if rss_start is None and time.monotonic() - t0 >= min(60.0, 0.2 * 60 * a.minutes):
                rss_start = {n: rss_mb(p.pid) for n, p in procs.items()}
                t_rss = time.monotonic()
        rss_end = {n: rss_mb(p.pid) for n, p in procs.items()}
        wall = time.monotonic() - t0
    finally:
        stop.set()
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        h.close()
        ctx.try_shutdown()

    with lock:
        ns = [m for _, m in node_statuses]
        lat = np.array([m.latency_total_ms for m in ns if m.state_name in ("action_published", "rejected")
                        and m.latency_total_ms > 0])
        decisions = len(lat)
        max_age = max((m.cloud_age_s for m in ns), default=float("nan"))
        n_rate = len(ns) / wall
        b_rate = len(bridge_statuses) / wall
    report = {
        "minutes": wall / 60.0,
        "cloud": f"{a.width}x{a.height} organized",
        "clouds_published": published,
        "cloud_rate_hz": published / wall,
        "episodes": episodes,
        "node_decisions": decisions,
        "clouds_dropped_by_design": published - decisions,
        "latency_ms_p50": float(np.percentile(lat, 50)) if decisions else None,
        "latency_ms_p99": float(np.percentile(lat, 99)) if decisions else None,
        "max_cloud_age_s": max_age,
        "node_status_hz": n_rate,
        "bridge_status_hz": b_rate,
        "rss_mb_start": rss_start,
        "rss_mb_end": rss_end,
        "rss_drift_pct": ({n: 100.0 * (rss_end[n] - rss_start[n]) / rss_start[n] for n in rss_end}
                          if rss_start else None),
        "rss_window_s": wall - (t_rss - t0) if rss_start else None,
    }
    print(json.dumps(report, indent=2))
    if a.json:
        a.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
