"""Run the scripted expert in the simulation without ROS.

``run_episode`` resets the world with a seed, plans the task's keyframes and executes them one
after the other, checking success after each; an optional ``on_frame`` callback sees the world
every ``frame_dt`` seconds of sim time (demo recording hooks in there).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

from .executor import KeyframeExecutor


@dataclass
class EpisodeResult:
    task: str
    seed: int
    instruction: str
    success: bool
    keyframes: int
    sim_time: float
    wall_time: float
    failure: str = ""
    keyframe_log: list = field(default_factory=list)


def run_episode(world, seed: int, *, on_keyframe=None, step_hook=None, after_keyframe=None, stop_on_success=True,
                chunk: int = 10, reset: bool = True) -> EpisodeResult:
    """on_keyframe(world, index, kf) is called when the expert issues a keyframe (before motion),
    after_keyframe(world, index, kf) when its motion and gripper action are done (before the
    success check); step_hook(world) after every chunk of ``chunk`` physics steps."""
    t_wall = time.perf_counter()
    ep = world.reset(seed=seed) if reset else world.episode
    task = world.task
    t0 = world.time
    kfs = task.expert(world)
    ex = KeyframeExecutor(world)
    failure = ""
    done = 0
    success = False
    for i, kf in enumerate(kfs):
        if on_keyframe is not None:
            on_keyframe(world, i, kf)
        ok, why = ex.plan(kf.pos, kf.quat, kf.gripper_open, kf.collision_avoidance)
        if not ok:
            failure = f"keyframe {i} ({kf.name}): {why}"
            break
        t_end = world.time + 20.0
        while world.controller.busy() and world.time < t_end:
            world.step(nsteps=chunk)
            if step_hook is not None:
                step_hook(world)
        done += 1
        if after_keyframe is not None:
            after_keyframe(world, i, kf)
        if task.success(world):
            success = True
            if stop_on_success:
                break
    if not stop_on_success:
        success = task.success(world)
    return EpisodeResult(
        task=task.name,
        seed=seed,
        instruction=ep.get("instruction", ""),
        success=success,
        keyframes=done,
        sim_time=world.time - t0,
        wall_time=time.perf_counter() - t_wall,
        failure=failure if not success else "",
        keyframe_log=[k.name for k in kfs[:done]],
    )
