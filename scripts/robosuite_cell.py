#!/usr/bin/env python3
"""Run a robosuite UR5e task as a UR5 cell over ROS 2: the same interfaces as scripts/sim_cell.py
(and a real cell), so that `pdfactor bridge` and `pdfactor node` drive it unchanged.

    source scripts/env.sh
    .venv/bin/python scripts/robosuite_cell.py --task robosuite_lift --seed 3 [--camera agentview]
        [--width 128 --height 96] [--rate 5] [--noise] [--calib-error-m M --calib-error-deg D]
        [--realtime-factor 1] [--episode-every 60] [--reset-on-success] [--duration S]

The physics is robosuite 1.5.2's (its own venv, .venv-robosuite, installed by scripts/setup.sh;
scripts/robosuite_server.py): its scene, placement randomisation (seeded per episode) and
``_check_success()``. This process publishes, like a camera driver and the UR driver:
  * the camera's organized cloud on /points in ``<camera>_camera_color_optical_frame``, with
    base_link → ``<camera>_camera_link`` → optical frame on /tf_static (robosuite's cameras are
    fixed: the calibration);
  * /joint_states (the six UR joints + ``finger_joint``, 0 open .. 0.8 closed), /clock;
and executes /scaled_joint_trajectory_controller/joint_trajectory, the FollowJointTrajectory
action of the same controller and /gripper_controller/command (scripts/sim/README.md has the
details of each), and publishes each episode's instruction on /instruction (robosuite has no
language: sim/robosuite_tasks.py writes them). base_link is robosuite's ``robot0_base`` frame;
its table top is at z = -0.112 m (config/robosuite_bridge.yaml). Actions on /pdfactor/action are
left to `pdfactor bridge`. Ctrl-C stops it.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import time

import sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from sim.robosuite_tasks import TASKS
from sim.robosuite_world import CAMERAS


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="robosuite_lift", choices=sorted(TASKS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--camera", default="agentview", choices=CAMERAS)
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--rate", type=float, default=5.0, help="camera rate, Hz (sim time)")
    ap.add_argument("--js-rate", type=float, default=125.0, help="joint state rate, Hz (sim time)")
    ap.add_argument("--noise", action="store_true", help="Kinect-like depth noise and dropout")
    ap.add_argument("--calib-error-m", type=float, default=0.0, metavar="M",
                    help="published base_link->camera_link translation error, metres (exact)")
    ap.add_argument("--calib-error-deg", type=float, default=0.0, metavar="D",
                    help="published base_link->camera_link rotation error, degrees (exact)")
    ap.add_argument("--realtime-factor", type=float, default=1.0)
    ap.add_argument("--episode-every", type=float, default=0.0, help="new episode every N sim seconds (0 = never)")
    ap.add_argument("--reset-on-success", action="store_true")
    ap.add_argument("--duration", type=float, default=0.0, help="stop after N wall seconds (0 = run until Ctrl-C)")
    a = ap.parse_args(argv)

    import rclpy

    from sim.cell import SimCell
    from sim.cloud import DepthNoise
    from sim.robosuite_world import RobosuiteError, RobosuiteWorld

    try:
        world = RobosuiteWorld(a.task, cameras=(a.camera,), width=a.width, height=a.height, seed=a.seed)
    except RobosuiteError as e:
        print(f"[robosuite_cell] {e}", file=sys.stderr)
        return 1
    os.environ.setdefault("ROS_DISTRO", "jazzy")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    try:
        cell = SimCell(ctx, None, world=world, camera_rate_hz=a.rate, js_rate_hz=a.js_rate,
                       noise=DepthNoise(enabled=a.noise), direct_mode=False, realtime_factor=a.realtime_factor,
                       seed=a.seed, camera_frame="optical", calib_error_m=a.calib_error_m,
                       calib_error_deg=a.calib_error_deg)
    except ValueError as e:
        world.close()
        ap.error(str(e))
    stop = {"flag": False}
    signal.signal(signal.SIGINT, lambda *_: stop.update(flag=True))
    signal.signal(signal.SIGTERM, lambda *_: stop.update(flag=True))
    cell.start()
    seed = a.seed
    ep = cell.reset(seed)
    print(f"[robosuite_cell] {a.task} seed {seed}: cloud on {cell.camera.streams[0].topic} in "
          f"{cell.camera.streams[0].frame_id}; '{ep['instruction']}', objects {ep['objects']}", flush=True)
    t_wall0 = time.monotonic()
    last_report = 0.0
    try:
        while not stop["flag"]:
            time.sleep(0.1)
            if cell.loop_error:
                raise cell.loop_error
            t_ep = world.time - cell.episode["start_sim_time"]
            success = world.success()
            if (a.reset_on_success and success) or (a.episode_every > 0 and t_ep > a.episode_every):
                print(f"[robosuite_cell] episode seed {seed} ends: {'success' if success else 'no success'} "
                      f"after {t_ep:.1f}s", flush=True)
                seed += 1
                ep = cell.reset(seed)
                print(f"[robosuite_cell] {a.task} seed {seed}: '{ep['instruction']}', objects {ep['objects']}",
                      flush=True)
            now = time.monotonic() - t_wall0
            if now - last_report > 10.0:
                last_report = now
                print(f"[robosuite_cell] sim {world.time:7.1f}s  clouds {cell.camera.published}  "
                      f"joint_states {cell.robot.js_published}  success {success}", flush=True)
            if a.duration and now > a.duration:
                break
    finally:
        cell.stop()
        world.close()
        ctx.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
