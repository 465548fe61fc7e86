#!/usr/bin/env python3
"""The node's decision latency through ROS 2, split by stage, versus cloud size, one or two
policy stages, preset, candidates × steps and threads: the README's scaling table.

    source scripts/env.sh
    .venv/bin/python scripts/latency_table.py [--decisions 20] [--rows all|points|...] [--json out.json]

Each row starts `target/release/pdfactor node --params config/sim.yaml` (the shipped micro policy
unless the row names another preset, which then runs seeded random weights) with the row's
`-p` overrides on a free ROS domain, and no executor (`topics.execution_status:=""`,
`trigger.retry_s:=0`: the node decides on every new cloud). An rclpy publisher sends organized
x,y,z,rgb clouds of the table scene (ros_harness.scene_arrays) in base_link at --rate, joint
states at HOME at 125 Hz and one instruction. The row's figures are the medians and p95 of the
latency fields of the node's action_published/rejected statuses over --decisions decisions
(the first two are dropped: warm-up). Threads are set with RAYON_NUM_THREADS.

Prints a Markdown table with the CPU named (and writes the rows with --json).
"""
from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FIELDS = ("decode", "encode", "sample", "safety", "total")
INSTRUCTION = "pick up the red block and put it in the bowl"
SECOND_CAMERA = "/left/points"  # a row's second camera publishes the same cloud here

# (group, label, width, height, node overrides, environment)
ROWS = [
    ("points", "128×96 (sim camera)", 128, 96, [], {}),
    ("points", "320×288, binned to 128", 320, 288, [], {}),
    ("points", "640×576 (Azure Kinect NFOV), binned to 128", 640, 576, [], {}),
    ("points", "640×576, full resolution (cloud.max_width 0)", 640, 576, ["cloud.max_width:=0"], {}),
    ("points", "two cameras, 640×576 each, binned to 128", 640, 576, [f"topics.points:=[/points,{SECOND_CAMERA}]"], {}),
    ("stages", "two stages (PDFactor-2), 640×576 binned", 640, 576,
     ["policy.stages:=2", "policy.fine_weights:=models/micro_fine.safetensors"], {}),
    ("preset", "tiny, 640×576 binned", 640, 576, ["policy.preset:=tiny"], {}),
    ("preset", "small, 640×576 binned", 640, 576, ["policy.preset:=small"], {}),
    ("preset", "base, 640×576 binned", 640, 576, ["policy.preset:=base"], {}),
    ("sampling", "32 × 10 steps, 640×576 binned", 640, 576, ["policy.steps:=10"], {}),
    ("sampling", "64 × 40 steps, 640×576 binned", 640, 576, ["policy.candidates:=64"], {}),
    ("threads", "1 thread, 640×576 binned", 640, 576, [], {"RAYON_NUM_THREADS": "1"}),
    ("threads", "1 thread, 640×576 full resolution", 640, 576, ["cloud.max_width:=0"], {"RAYON_NUM_THREADS": "1"}),
]


def overrides_for(row_overrides: list[str]) -> list[str]:
    base = ["topics.execution_status:=", "trigger.retry_s:=0", "trigger.max_keyframes:=0"]
    if any(o.startswith("policy.preset:=") for o in row_overrides):
        base += ["policy.weights:=", "policy.random_weights:=true"]
    out = []
    for o in base + row_overrides:
        out += ["-p", o]
    return out


def measure(binary: Path, width: int, height: int, overrides: list[str], env_extra: dict, *,
            decisions: int, rate_hz: float, timeout_s: float, log_name: str) -> dict:
    """One row: the latency fields of `decisions` decisions (medians, p95) and the point count."""
    import rclpy
    from pdfactor_msgs.msg import PolicyStatus
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    import ros_harness as rh
    from evaluate import PolicyProcess

    domain = rh.free_domain_id()
    log = ROOT / "build" / "latency_table" / f"{log_name}.log"
    node = PolicyProcess(binary, str(ROOT / "config" / "sim.yaml"), domain, log,
                         extra_args=overrides_for(overrides), env_extra=env_extra)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    h = rh.HarnessNode("latency_table", context=ctx)
    lock = threading.Lock()
    seen: list = []

    def on_status(m):
        if m.state_name in ("action_published", "rejected") and m.latency_total_ms > 0:
            with lock:
                seen.append(m)

    rel = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=100)
    h.node.create_subscription(PolicyStatus, "/pdfactor/status", on_status, rel)
    cloud = rh.make_cloud(width=width, height=height)
    publishers = [h.pubs.cloud]
    if any(o.startswith("topics.points:=") and SECOND_CAMERA in o for o in overrides):
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import PointCloud2
        publishers.append(h.node.create_publisher(PointCloud2, SECOND_CAMERA, qos_profile_sensor_data))
    h.pubs.start_joint_states(125.0)
    stop = threading.Event()

    def clouds():
        period, nxt = 1.0 / rate_hz, time.monotonic()
        while not stop.is_set():
            cloud.header.stamp = h.pubs.now()
            for pub in publishers:
                pub.publish(cloud)
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))

    try:
        if not h.wait_for_subscribers(h.pubs.instruction, 1, timeout=30):
            raise RuntimeError(f"the node never subscribed to the instruction: see {log}")
        h.pubs.publish_instruction(INSTRUCTION)
        threading.Thread(target=clouds, daemon=True).start()
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with lock:
                if len(seen) >= decisions + 2:
                    break
            if not node.alive():
                raise RuntimeError(f"the node exited with {node.proc.returncode}: see {log}")
            time.sleep(0.2)
    finally:
        stop.set()
        node.stop()
        h.close()
        ctx.try_shutdown()
    with lock:
        used = seen[2:]
    if not used:
        raise RuntimeError(f"no decision within {timeout_s:.0f} s: see {log}")
    out = {"decisions": len(used), "rejected": sum(m.state_name == "rejected" for m in used),
           "pixels": width * height * len(publishers)}
    for f in FIELDS:
        v = np.array([getattr(m, f"latency_{f}_ms") for m in used], dtype=float)
        out[f"{f}_ms_p50"] = float(np.median(v))
        out[f"{f}_ms_p95"] = float(np.percentile(v, 95))
    return out


def format_table(rows: list[dict], cpu: str) -> str:
    head = "| row | pixels | decode | encode | sample | safety | total p50 | total p95 |\n"
    head += "|---|---|---|---|---|---|---|---|\n"
    lines = []
    for r in rows:
        cells = [f"{r[f'{f}_ms_p50']:.1f}" for f in FIELDS[:4]]
        lines.append(f"| {r['label']} | {r['pixels'] // 1000} k | " + " | ".join(cells)
                     + f" | **{r['total_ms_p50']:.1f}** | {r['total_ms_p95']:.1f} |")
    return f"Medians in ms over the decisions of each row ({cpu}).\n\n" + head + "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--decisions", type=int, default=20, help="decisions per row (after 2 warm-up ones)")
    ap.add_argument("--rate", type=float, default=5.0, help="cloud rate (Hz)")
    ap.add_argument("--rows", default="all", help="comma list of row groups: points, stages, preset, sampling, threads")
    ap.add_argument("--binary", type=Path, default=ROOT / "target" / "release" / "pdfactor")
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds per row")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    if not a.binary.exists():
        ap.error(f"{a.binary} not found: build it with `cargo build --release`")
    groups = {g for g, *_ in ROWS} if a.rows == "all" else set(a.rows.split(","))
    unknown = groups - {g for g, *_ in ROWS}
    if unknown:
        ap.error(f"unknown row groups {sorted(unknown)}")

    from evaluate import run_conditions

    conditions = run_conditions("config/sim.yaml", None)
    cpu = f"{conditions['cpu']}, {conditions['cpu_count']} cores, AVX-512 {'yes' if conditions['cpu_avx512'] else 'no'}"
    rows = []
    for i, (group, label, w, hgt, overrides, env) in enumerate(ROWS):
        if group not in groups:
            continue
        r = measure(a.binary, w, hgt, overrides, env, decisions=a.decisions, rate_hz=a.rate, timeout_s=a.timeout,
                    log_name=f"row{i}_{group}")
        r.update(group=group, label=label, width=w, height=hgt, overrides=overrides, env=env)
        rows.append(r)
        print(f"{label}: total p50 {r['total_ms_p50']:.1f} ms (p95 {r['total_ms_p95']:.1f}), "
              f"safety {r['safety_ms_p50']:.1f} ms", file=sys.stderr, flush=True)
    print(format_table(rows, cpu))
    if a.json:
        a.json.write_text(json.dumps({"conditions": conditions, "rate_hz": a.rate, "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
