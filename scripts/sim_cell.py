#!/usr/bin/env python3
"""Run the simulated UR5e workcell as ROS 2 nodes (fake camera + fake robot, one process).

    source scripts/env.sh
    .venv/bin/python scripts/sim_cell.py --task pick_place_bowl --seed 3 [--rate 5] [--width 128 --height 96]
        [--cameras front,left] [--noise] [--no-direct] [--allow-untrained] [--episode-every 60]
        [--obstacle X,Y,Z,HX,HY,HZ ...] [--camera-frame base_link|optical]
        [--calib-error-m M --calib-error-deg D [--calib-seed S]]

Both nodes share one MuJoCo world (the camera must see what the robot does), so they run in one
process: ``fake_camera`` publishes the clouds, ``fake_robot`` publishes /joint_states, /instruction,
/clock, /fake_robot/action_result and obeys /scaled_joint_trajectory_controller/joint_trajectory,
/gripper_controller/command and (direct mode, default on) /pdfactor/action. See
scripts/sim/robot.py and scripts/sim/camera.py for the exact interfaces.

Camera frame: ``--camera-frame base_link`` (default) publishes one cloud on /points in base_link,
several cameras stacked into one organized cloud. ``--camera-frame optical`` publishes what a
real driver does: each camera's cloud in ``<name>_camera_color_optical_frame`` (on /points with
one camera, on /<name>/points with several) and one latched tf2_msgs/TFMessage on /tf_static with
base_link → ``<name>_camera_link`` (the hand-eye calibration) and ``<name>_camera_link`` →
``<name>_camera_color_optical_frame`` per camera. ``--calib-error-m M --calib-error-deg D`` make
each published base_link → camera_link transform wrong by exactly M metres and D degrees (seeded
directions per camera, ``--calib-seed``, default ``--seed``); the points stay in the true frame.
The cell resets to a new seeded episode at start (publishing its instruction), every
``--episode-every`` sim seconds if given, and when a task succeeds with ``--reset-on-success``.
Ctrl-C stops it.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import time

import sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from sim.camera_options import add_camera_args, camera_options
from sim.tasks import TASKS


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="pick_place_bowl", choices=sorted(TASKS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=float, default=5.0, help="camera rate, Hz (sim time)")
    ap.add_argument("--js-rate", type=float, default=125.0, help="joint state rate, Hz (sim time)")
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    add_camera_args(ap)
    ap.add_argument("--noise", action="store_true", help="Kinect-like depth noise and dropout")
    ap.add_argument("--dropout", type=float, default=0.01, help="random pixel dropout with --noise")
    ap.add_argument("--no-direct", action="store_true", help="do not execute /pdfactor/action")
    ap.add_argument("--allow-untrained", action="store_true", help="execute actions flagged untrained")
    ap.add_argument("--realtime-factor", type=float, default=1.0)
    ap.add_argument("--episode-every", type=float, default=0.0, help="new episode every N sim seconds (0 = never)")
    ap.add_argument("--reset-on-success", action="store_true")
    ap.add_argument("--obstacle", action="append", default=[], metavar="X,Y,Z,HX,HY,HZ",
                    help="static box obstacle (centre and half sizes in base_link, m); repeatable")
    ap.add_argument("--duration", type=float, default=0.0, help="stop after N wall seconds (0 = run until Ctrl-C)")
    a = ap.parse_args(argv)
    cam = camera_options(ap, a)

    import rclpy

    from sim.cell import SimCell
    from sim.cloud import DepthNoise
    from sim.world import Obstacle

    obstacles = []
    for i, text in enumerate(a.obstacle):
        v = [float(x) for x in text.split(",")]
        if len(v) != 6 or min(v[3:]) <= 0:
            ap.error(f"--obstacle {text!r}: need X,Y,Z,HX,HY,HZ with positive half sizes")
        obstacles.append(Obstacle(f"box{i}", tuple(v[:3]), tuple(v[3:])))

    os.environ.setdefault("ROS_DISTRO", "jazzy")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    calib = cam["calibration"]
    cell = SimCell(ctx, a.task, cameras=cam["cameras"], camera_rate_hz=a.rate,
                   js_rate_hz=a.js_rate, noise=DepthNoise(enabled=a.noise, dropout=a.dropout),
                   direct_mode=not a.no_direct, allow_untrained=a.allow_untrained, realtime_factor=a.realtime_factor,
                   seed=a.seed, obstacles=obstacles, camera_frame=cam["camera_frame"], calib_error_m=calib.error_m,
                   calib_error_deg=calib.error_deg, calib_seed=calib.seed)
    stop = {"flag": False}
    signal.signal(signal.SIGINT, lambda *_: stop.update(flag=True))
    signal.signal(signal.SIGTERM, lambda *_: stop.update(flag=True))
    cell.start()
    print(f"[sim_cell] clouds ({cam['camera_frame']} frame): "
          + ", ".join(f"{s.topic} in {s.frame_id}" for s in cell.camera.streams)
          + (", camera frames on /tf_static (fake_camera logs the calibration error)"
             if cell.camera.tf_pub is not None else ""), flush=True)
    seed = a.seed
    ep = cell.reset(seed)
    print(f"[sim_cell] task {a.task} seed {seed}: '{ep['instruction']}'", flush=True)
    t_wall0 = time.monotonic()
    last_report = 0.0
    try:
        while not stop["flag"]:
            time.sleep(0.05)
            if cell.loop_error:
                raise cell.loop_error
            w = cell.world
            with w.lock:
                t_ep = w.time - cell.episode["start_sim_time"]
                success = w.task.success(w)
            if (a.reset_on_success and success) or (a.episode_every > 0 and t_ep > a.episode_every):
                print(f"[sim_cell] episode seed {seed} ends: {'success' if success else 'no success'} "
                      f"after {t_ep:.1f}s", flush=True)
                seed += 1
                ep = cell.reset(seed)
                print(f"[sim_cell] task {a.task} seed {seed}: '{ep['instruction']}'", flush=True)
            now = time.monotonic() - t_wall0
            if now - last_report > 10.0:
                last_report = now
                print(f"[sim_cell] sim {w.time:7.1f}s  clouds {cell.camera.published}  "
                      f"joint_states {cell.robot.js_published}  actions {len(cell.robot.results)}  success {success}",
                      flush=True)
            if a.duration and now > a.duration:
                break
    finally:
        cell.stop()
        ctx.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
