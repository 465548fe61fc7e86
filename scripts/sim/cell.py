"""The simulated cell over ROS 2: one World, a fake camera node and a fake robot node in one
process, a sim-loop thread that steps physics paced against the wall clock, and an rclpy
executor thread for the subscriptions.

    cell = SimCell(context, "pick_place_bowl")   # task None: an empty table (planner tests)
    cell.start()                # optical camera frame: publishes /tf_static first
    cell.reset(seed=3)          # new episode; publishes /instruction
    ...
    cell.stop()
"""
from __future__ import annotations

import threading
import time

from .camera import CameraNode
from .cloud import DepthNoise
from .frames import CalibrationError, check_camera_options
from .robot import RobotNode
from .rostime import SimClock
from .tasks import make_task
from .world import FRONT_CAMERA, LEFT_CAMERA, CameraSpec, World, WorldConfig

CAMERAS = {"front": FRONT_CAMERA, "left": LEFT_CAMERA}


def camera_specs(names=("front",), width=128, height=96):
    """CameraSpecs of the named cameras (front, left) at the given image size."""
    names = list(names)
    unknown = [n for n in names if n not in CAMERAS]
    if unknown:
        raise ValueError(f"unknown camera {', '.join(map(repr, unknown))}: expected names among {', '.join(CAMERAS)}")
    if not names or len(set(names)) != len(names):
        raise ValueError(f"cameras must be one or more distinct names among {', '.join(CAMERAS)}, got {names}")
    out = []
    for n in names:
        c = CAMERAS[n]
        out.append(CameraSpec(c.name, c.pos, c.lookat, c.fovy, width, height))
    return out


class SimCell:
    """``world``: a prebuilt world instead of the MuJoCo cell's (``RobosuiteWorld``: a robosuite
    task; then ``task``, ``cameras`` and ``obstacles`` stay unset; its creator closes it).
    ``camera_frame``: "base_link" (one merged, calibrated cloud on /points) or "optical" (each
    camera's cloud in its optical frame plus /tf_static; see camera.py). ``calib_error_m`` /
    ``calib_error_deg`` (optical only): the published base_link→camera_link transforms are off by
    exactly that much, in directions drawn from ``calib_seed`` (default: ``seed``)."""

    CHUNK_STEPS = 4  # physics steps between sim-loop housekeeping (8 ms at dt = 2 ms)

    def __init__(self, context, task: str, *, cameras=None, camera_rate_hz: float = 5.0, js_rate_hz: float = 125.0,
                 noise: DepthNoise | None = None, direct_mode: bool = True, allow_untrained: bool = False,
                 realtime_factor: float = 1.0, publish_clock: bool = True, seed: int = 0, obstacles=(),
                 camera_frame: str = "base_link", calib_error_m: float = 0.0, calib_error_deg: float = 0.0,
                 calib_seed: int | None = None, world=None):
        self.context = context
        calibration = CalibrationError(calib_error_m, calib_error_deg, seed if calib_seed is None else calib_seed)
        check_camera_options(camera_frame, calibration)  # bad options fail before the world is built
        if world is not None and (task or cameras or obstacles):
            raise ValueError("SimCell: a given world brings its own task, cameras and obstacles")
        self.world = world or World(make_task(task) if task else None,
                                    WorldConfig(cameras=cameras or camera_specs(), obstacles=list(obstacles)))
        self.clock = SimClock()
        self.camera = CameraNode(context, self.world, self.clock, rate_hz=camera_rate_hz, noise=noise, seed=seed,
                                 camera_frame=camera_frame, calibration=calibration)
        self.robot = RobotNode(context, self.world, self.clock, js_rate_hz=js_rate_hz, direct_mode=direct_mode,
                               allow_untrained=allow_untrained, publish_clock=publish_clock)
        self.realtime_factor = realtime_factor
        self._stop = threading.Event()
        self._threads = []
        self._reset_request = None
        self._reset_done = threading.Condition()
        self.episode = None
        self.extra_nodes = []
        self.loop_error = None
        self.on_chunk = []  # callables(world) run in the sim thread after each chunk

    # ------------------------------------------------------------------ lifecycle
    def start(self):
        from rclpy.executors import SingleThreadedExecutor

        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.camera.node)
        self.executor.add_node(self.robot.node)
        for n in self.extra_nodes:
            self.executor.add_node(n)
        with self.world.lock:
            now_ns = self.clock.ros_ns(self.world.time)
        self.camera.publish_static_tf(now_ns)
        t1 = threading.Thread(target=self._spin, name="sim-ros", daemon=True)
        t2 = threading.Thread(target=self._loop, name="sim-loop", daemon=True)
        self._threads = [t1, t2]
        t1.start()
        t2.start()

    def add_node(self, node):
        self.extra_nodes.append(node)
        if hasattr(self, "executor"):
            self.executor.add_node(node)

    def stop(self):
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5)
        try:
            self.executor.shutdown(timeout_sec=1.0)
        except Exception:
            pass
        self.camera.destroy()
        self.robot.destroy()

    def _spin(self):
        while not self._stop.is_set() and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception as e:  # context shut down under us
                if self._stop.is_set() or not self.context.ok():
                    break
                raise e

    # ------------------------------------------------------------------ episodes
    def reset(self, seed: int, publish_instruction: bool = True, timeout: float = 30.0) -> dict:
        """Reset the world in the sim thread (the GL context lives there); returns the episode."""
        with self._reset_done:
            self._reset_request = seed
            if not self._reset_done.wait_for(lambda: self._reset_request is None or self.loop_error, timeout):
                raise TimeoutError("sim loop did not reset the world")
        if self.loop_error:
            raise RuntimeError("sim loop died") from self.loop_error
        if publish_instruction and "instruction" in self.episode:
            self.robot.publish_instruction(self.episode["instruction"])
        return self.episode

    def _do_reset(self, seed):
        w = self.world
        t_prev = w.time
        with w.lock:
            ep = w.reset(seed=seed)
            # Keep sim time (and so stamps) monotonic across episodes.
            settle = w.time
            w.set_time(t_prev + settle + 0.01)
        self.robot.on_reset()
        self.camera.reset_schedule()
        self.episode = dict(ep, seed=seed, start_sim_time=w.time)

    # ------------------------------------------------------------------ sim loop
    def _loop(self):
        try:
            w = self.world
            wall0 = time.monotonic()
            sim0 = w.time
            while not self._stop.is_set():
                if self._reset_request is not None:
                    with self._reset_done:
                        self._do_reset(self._reset_request)
                        self._reset_request = None
                        self._reset_done.notify_all()
                    wall0, sim0 = time.monotonic(), w.time
                w.step(nsteps=self.CHUNK_STEPS)
                t = w.time
                self.robot.tick(t)
                self.camera.maybe_publish(t)
                for f in self.on_chunk:
                    f(w)
                # Pace: sim time advances at realtime_factor x wall time.
                ahead = (t - sim0) / self.realtime_factor - (time.monotonic() - wall0)
                if ahead > 0:
                    time.sleep(ahead)
                elif ahead < -0.5:  # far behind (slow machine): do not try to catch up in a burst
                    wall0, sim0 = time.monotonic(), t
        except Exception as e:
            self.loop_error = e
            with self._reset_done:
                self._reset_done.notify_all()
            raise
        finally:
            self.world.close_renderers()
