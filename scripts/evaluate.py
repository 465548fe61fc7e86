#!/usr/bin/env python3
"""Closed-loop evaluation in the simulated cell, through ROS 2.

    .venv/bin/python scripts/evaluate.py --tasks pick_place_bowl press_button --episodes 25 --seed 1 \
        [--policy expert|node] [--executor bridge|direct] [--json out/eval.json] [--params config/sim.yaml]
        [--cameras front,left] [--camera-frame base_link|optical] [--calib-error-m M --calib-error-deg D]

The cell (fake camera + fake robot) runs in this process; the policy talks to it only over ROS
topics: /points, /joint_states, /instruction in, /pdfactor/action out. ``--policy node`` starts
``target/release/pdfactor node --params <params>``; ``--policy expert`` runs the scripted expert
as a ROS node that behaves like it (sanity reference for the whole path).

Who executes the actions (``--executor``):
- ``bridge`` (default, as on a real cell): ``target/release/pdfactor bridge --params
  config/sim_bridge.yaml`` checks and plans each action and drives the robot through the UR
  driver's interfaces (JointTrajectory topic, gripper command); the robot does not execute
  /pdfactor/action itself. The node waits for the bridge's final status of each action
  (``topics.execution_status``, its default) before it infers the next one.
- ``direct`` (for debugging the policy without the planner): the robot's direct mode executes
  /pdfactor/action (its own IK + straight moves) and reports on /fake_robot/action_result, which
  the node is pointed at (``-p topics.execution_status:=/fake_robot/action_result``).

``--camera-frame optical`` makes the cell publish as a real camera driver does (each camera's
cloud in ``<name>_camera_color_optical_frame``, on /points with one camera and /<name>/points
with several, plus the camera frames on /tf_static), with ``--calib-error-m`` / ``--calib-error-deg``
of hand-eye calibration error in the published transforms (scripts/sim_cell.py explains them).

Episode ``e`` of task ``t`` uses scene seed ``seed·100003 + 1009·t.seed_index + e``, whichever
``--tasks`` are given: a subset runs the full evaluation's episodes. Each task's ``seed_index`` is
fixed (scripts/sim/tasks.py: the five base tasks 0–4, their places in the sorted list of five,
later tasks 5, 6, ...), so adding a task changes no other task's scenes. ``--tasks`` defaults to
the five base tasks, the ones the shipped policy is trained on; the harder tasks (stack_three,
press_two_buttons, block_in_named_bowl, open_named_drawer) run when named. robosuite's tasks
(``--tasks robosuite_lift robosuite_stack robosuite_pick_place_can``, scripts/sim/robosuite_tasks.py,
seed_index 100, 101, 102) run in the robosuite cell instead (docs/robosuite.md): its agentview
camera in the optical frame, config/robosuite_bridge.yaml, robosuite's ``_check_success()``; not
mixed with the MuJoCo tasks.
``--dataset DIR`` (repeatable: the training and validation datasets) refuses to run when one of
those scenes is in a dataset; the shipped policy's data (seeds 1000..1019, 2000..2003,
3000..3019) is disjoint from every ``--seed`` ≥ 1.

An episode ends on success, after ``--max-keyframes`` actions (default: the task's), or after
``--timeout`` seconds of sim time. Prints a per-task table (success rate, mean over tasks,
keyframes per episode, policy latency median/p90 = cloud publication → action received by the
robot) and writes the same as JSON. Each rate comes with its 95% interval (Wilson per task; for
the mean over tasks, a normal approximation): at 25 episodes a task's interval is ±15–20 points,
so read differences between runs against it. With ``--policy node``, on tasks with several valid answers
(pick_any_block) it also records the candidates the node samples for the first action (from its
marker topic) and reports how often they cover every answer.

Each episode of the JSON also keeps what it takes to read a failure afterwards: ``plan`` (the
scripted expert's keyframes for the scene at its start: TCP position and gripper_open),
``bodies`` (start positions of the scene's coloured objects), ``top`` / ``bottom`` / ``target``
(the instructed ones, where the task has them; ``named`` has every instructed role, e.g. stack_three's
``middle``, press_two_buttons' ``first`` / ``second``, block_in_named_bowl's ``bowl``), ``opening``
(the instructed drawer's final opening, m; open_named_drawer also every drawer's, ``openings``) and
``results`` (every action the robot answered: pose, gripper_open, executed or rejected and why,
sim time received).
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

import sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from sim.camera_options import add_camera_args, camera_options
from sim.robosuite_tasks import TASKS as ROBOSUITE_TASKS
from sim.tasks import BASE_TASKS, TASKS

ROOT = Path(__file__).resolve().parents[1]

DEFAULT_TIMEOUT_S = 60.0


def env_sh_vars() -> dict:
    """Variables exported by scripts/env.sh (ROS_DISTRO, RMW, FastDDS profile)."""
    env_sh = ROOT / "scripts" / "env.sh"
    if not env_sh.exists():
        return {"ROS_DISTRO": "jazzy"}
    out = subprocess.run(["bash", "-c", 'source "$1" >/dev/null && env -0', "bash", str(env_sh)],
                         check=True, capture_output=True,
                         env={"PATH": os.environ.get("PATH", "/usr/bin:/bin")}).stdout.decode()
    env = dict(kv.split("=", 1) for kv in out.split("\0") if "=" in kv)
    keep = ("ROS_DISTRO", "RMW_IMPLEMENTATION", "FASTRTPS_DEFAULT_PROFILES_FILE")
    return {k: env[k] for k in keep if k in env}


def percentile(v, q):
    return float(np.percentile(v, q)) if len(v) else None


Z95 = 1.959963984540054  # two-sided 95% normal quantile


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """95% Wilson score interval of a success rate: unlike the normal approximation it stays
    inside [0, 1] and is not empty at 0 or n successes, which 25-episode tasks often hit."""
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact bounds there, not 1e-17 off
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (float(lo), float(hi))


def mean_rate_interval(tasks: list[tuple[int, int]], z: float = Z95) -> tuple[float, float]:
    """95% interval of the unweighted mean of per-task success rates (``(successes, episodes)``
    per task; independent binomials, normal approximation of the mean's variance)."""
    tasks = [(k, n) for k, n in tasks if n > 0]
    if not tasks:
        return (0.0, 1.0)
    rates = [k / n for k, n in tasks]
    mean = float(np.mean(rates))
    se = float(np.sqrt(sum(r * (1 - r) / n for r, (_, n) in zip(rates, tasks)))) / len(tasks)
    return (max(0.0, mean - z * se), min(1.0, mean + z * se))


EXECUTORS = ("bridge", "direct")
BRIDGE_PARAMS = "config/sim_bridge.yaml"
# robosuite's tasks (sim/robosuite_tasks.py) run in the robosuite cell: its table, its camera.
ROBOSUITE_BRIDGE_PARAMS = "config/robosuite_bridge.yaml"
ROBOSUITE_CAMERA = "agentview"
BRIDGE_STATUS_TOPIC = "/pdfactor/bridge_status"
DIRECT_RESULT_TOPIC = "/fake_robot/action_result"


class PolicyProcess:
    """`pdfactor <command> --params <params>` (the node, or the bridge with command="bridge")."""

    def __init__(self, binary: Path, params: str, domain_id: int, log_path: Path, extra_args=(),
                 command: str = "node", env_extra: dict | None = None):
        env = dict(os.environ)
        env.update(env_sh_vars())
        env["ROS_DOMAIN_ID"] = str(domain_id)
        env.update(env_extra or {})
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self.log = open(log_path, "wb")
        self.log_path = log_path
        self.proc = subprocess.Popen([str(binary), command, "--params", params, *extra_args], cwd=ROOT, env=env,
                                     stdin=subprocess.DEVNULL, stdout=self.log, stderr=subprocess.STDOUT)

    def alive(self):
        return self.proc.poll() is None

    def stop(self):
        if self.alive():
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.log.close()


def wait_for_transform(proc, child_frame: str, timeout_s: float = 30.0):
    """Block until ``proc`` (node or bridge) logs that it holds the transform to ``child_frame``:
    a latched /tf_static can reach a late reader well after its subscription matched, and an
    action answered before it is refused (no transform to base_link)."""
    needle = f"'{child_frame}' received".encode()
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if not proc.alive():
            raise RuntimeError(f"pdfactor exited (code {proc.proc.returncode}); log: {proc.log_path}")
        if needle in proc.log_path.read_bytes():
            return
        time.sleep(0.05)
    raise TimeoutError(f"no transform to {child_frame} within {timeout_s:.0f} s; log: {proc.log_path}")


def wait_for_bridge(results, proc, timeout_s: float = 30.0):
    """Block until the bridge publishes its status topic (it is up and discovered)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if not proc.alive():
            raise RuntimeError(f"the bridge exited (code {proc.proc.returncode}); log: {proc.log_path}")
        if results.bridge_up():
            return
        time.sleep(0.05)
    raise TimeoutError(f"the bridge did not publish {BRIDGE_STATUS_TOPIC} within {timeout_s:.0f} s; "
                       f"log: {proc.log_path}")


def episode_seed(seed: int, task: str, episode: int) -> int:
    """The scene seed of episode ``episode`` of ``task`` in the evaluation of ``seed`` (by the
    task's fixed ``seed_index``, not its place in TASKS)."""
    return seed * 100003 + {**TASKS, **ROBOSUITE_TASKS}[task].seed_index * 1009 + episode


def robosuite_run(tasks) -> bool:
    """Whether ``tasks`` are robosuite's (one run holds either kind, not both: one bridge with
    one table serves it)."""
    kinds = {t in ROBOSUITE_TASKS for t in tasks}
    if len(kinds) > 1:
        raise ValueError(f"tasks {', '.join(tasks)}: robosuite's ({', '.join(ROBOSUITE_TASKS)}) and the MuJoCo "
                         "cell's tasks run in separate evaluations")
    return kinds == {True}


def dataset_scenes(dataset: Path) -> set[tuple[str, int]]:
    """(task, scene seed) of every episode of a dataset: its manifest.json's bags, named as
    scripts/record_demos.py names them (``<task>_<seed>`` or ``<task>_<seed>v<variant>``)."""
    import re

    manifest = Path(dataset) / "manifest.json"
    if not manifest.is_file():
        raise FileNotFoundError(f"{manifest}: no dataset manifest (pdfactor extract writes it)")
    scenes = set()
    for ep in json.loads(manifest.read_text()).get("episodes", []):
        name = Path(ep["bag"]).name
        m = re.fullmatch(r"(?P<task>[a-z_]+)_(?P<seed>\d+)(v\d+)?", name)
        if m is None or m["task"] not in TASKS:
            raise ValueError(f"{manifest}: cannot tell the scene of bag '{name}' (expected <task>_<seed>[v<k>])")
        scenes.add((m["task"], int(m["seed"])))
    return scenes


def refuse_seen_scenes(tasks, episodes: int, seed: int, datasets) -> dict:
    """Raises when an evaluation episode would use a scene of one of ``datasets`` (training or
    validation data); returns what was checked, for the report."""
    seen = set()
    for d in datasets:
        seen |= dataset_scenes(Path(d))
    overlap = sorted((t, s) for t in tasks for s in (episode_seed(seed, t, e) for e in range(episodes))
                     if (t, s) in seen)
    if overlap:
        shown = ", ".join(f"{t} {s}" for t, s in overlap[:8])
        raise SystemExit(f"evaluate.py: {len(overlap)} evaluation scene(s) are in the given datasets ({shown}"
                         f"{', ...' if len(overlap) > 8 else ''}): choose another --seed")
    return {"datasets": [str(d) for d in datasets], "dataset_scenes": len(seen)}


def sha256_of(path: Path) -> str | None:
    import hashlib

    if not path.is_file():
        return None
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def run_conditions(node_params: str | None, bridge_params: str | None, node_args=()) -> dict:
    """What a reported number depends on besides the flags: the commit, the node's params file,
    its `-p` overrides (`node_args`) and the sha256 of the weights that ran (a `policy.weights`
    override wins over the file; a second stage's `policy.fine_weights` too), the bridge's params
    file, the CPU."""
    import platform

    out = {"node_params": node_params, "bridge_params": bridge_params, "weights": None, "weights_sha256": None,
           "fine_weights": None, "fine_weights_sha256": None, "node_overrides": [a for a in node_args if ":=" in a]}
    try:
        out["commit"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                                       check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        out["commit"] = None
    if node_params:
        import yaml

        doc = yaml.safe_load((ROOT / node_params).read_text()) or {}
        policy = ((doc.get("pdfactor") or {}).get("ros__parameters") or {}).get("policy") or {}
        for key in ("weights", "fine_weights"):
            path = policy.get(key)
            for a in node_args:
                if a.startswith(f"policy.{key}:="):
                    path = a.split(":=", 1)[1]
            if path:
                out[key] = path
                out[f"{key}_sha256"] = sha256_of(ROOT / path)
    cpu = platform.processor() or None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
        flags = Path("/proc/cpuinfo").read_text()
        out["cpu_avx512"] = " avx512f" in flags
    except OSError:
        pass
    out["cpu"] = cpu
    out["cpu_count"] = os.cpu_count()
    return out


def wait_for_policy(cell, proc, timeout_s: float = 30.0):
    """Block until the node's /instruction and cloud subscriptions (every cloud topic of the cell)
    have matched the cell's publishers. The instruction is published once per episode; a node that
    matches only after it (a cold start on a loaded machine) would sit out the whole first episode."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if not proc.alive():
            raise RuntimeError(f"the policy node exited (code {proc.proc.returncode}); log: {proc.log_path}")
        if cell.robot.instr_pub.get_subscription_count() > 0 and all(
                p.get_subscription_count() > 0 for p in cell.camera.pubs):
            return
        time.sleep(0.05)
    raise TimeoutError(f"the policy node did not subscribe to /instruction and {', '.join(cell.camera.topics)} "
                       f"within {timeout_s:.0f} s; log: {proc.log_path}")


class DirectResults:
    """The fake robot's direct-mode results (``cell.robot.results``)."""

    def __init__(self, cell):
        self.robot = cell.robot

    @property
    def results(self):
        return self.robot.results

    def pending(self) -> bool:
        return self.robot.pending is not None


class BridgeResults:
    """The bridge's final statuses as records like the fake robot's results: the action's
    ``sequence``, ``stamp_ns``, ``pose``, ``gripper_open``, ``received_wall`` / ``received_sim_time``
    (when this process received the action), ``result`` executed (``done``) or rejected
    (``failed``, ``reason`` = "check: reason")."""

    def __init__(self, context, cell):
        from pdfactor_msgs.msg import KeyframeAction
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String

        rel = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=100)
        self.cell = cell
        self.node = context_node(context, "evaluate_bridge_results")
        self.lock = threading.Lock()
        self.open = {}  # sequence -> the action's record, until its final status
        self.results = []
        self.node.create_subscription(KeyframeAction, "/pdfactor/action", self._on_action, rel)
        self.node.create_subscription(String, BRIDGE_STATUS_TOPIC, self._on_status, rel)

    def _on_action(self, m):
        p, o = m.pose.position, m.pose.orientation
        w = self.cell.world
        with w.lock:
            sim_time = w.time
        with self.lock:
            self.open[int(m.sequence)] = {
                "sequence": int(m.sequence), "episode_id": int(m.episode_id),
                "stamp_ns": m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec,
                "pose": [p.x, p.y, p.z, o.x, o.y, o.z, o.w], "gripper_open": bool(m.gripper_open),
                "received_sim_time": sim_time, "received_wall": time.monotonic(),
            }

    def _on_status(self, m):
        st = json.loads(m.data)
        if st.get("state") not in ("done", "failed"):
            return
        with self.lock:
            r = self.open.pop(int(st.get("sequence", -1)), None)
            if r is None:
                return
            done = st["state"] == "done"
            r.update(result="executed" if done else "rejected", state=st["state"],
                     reason="" if done else f"{st.get('check', '')}: {st.get('reason', '')}")
            self.results.append(r)

    def pending(self) -> bool:
        with self.lock:
            return bool(self.open)

    def bridge_up(self) -> bool:
        return self.node.count_publishers(BRIDGE_STATUS_TOPIC) > 0


#: A candidate "covers" an answer of a multi-answer task when it lies this close to the answer
#: object horizontally (metres; blocks are 4 cm wide).
COVER_RADIUS_M = 0.04


class CandidateRecorder:
    """Keeps the sampled candidates the node publishes as markers (the SPHERE_LIST of
    src/logic/node/markers.rs) with their arrival time, to check that a diffusion policy's samples cover
    every valid answer of a multi-answer task."""

    def __init__(self, context, topic: str = "/pdfactor/markers"):
        from pdfactor_msgs.msg import KeyframeAction
        from visualization_msgs.msg import Marker, MarkerArray

        self.sphere_list = Marker.SPHERE_LIST
        self.node = context_node(context, "evaluate_candidates")
        self.frames = []  # (header stamp ns = the observation cloud's, [N, 3] candidate positions)
        self.latest = (None, None)  # the newest action's position and candidates, for videos
        self.node.create_subscription(MarkerArray, topic, self._on_markers, 10)
        self.node.create_subscription(KeyframeAction, "/pdfactor/action", self._on_action, 10)

    def _on_markers(self, msg):
        for m in msg.markers:
            if m.type == self.sphere_list and m.points:
                stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                pts = np.array([[p.x, p.y, p.z] for p in m.points])
                self.frames.append((stamp, pts))
                self.latest = (self.latest[0], pts)
        del self.frames[:-200]

    def _on_action(self, msg):
        p = msg.pose.position
        self.latest = (np.array([p.x, p.y, p.z]), self.latest[1])

    def clear_latest(self):
        self.latest = (None, None)

    def first_after(self, stamp_ns: int):
        """Candidates of the first decision on a cloud taken at or after ``stamp_ns``."""
        return next((pts for t, pts in self.frames if t >= stamp_ns), None)


def context_node(context, name: str):
    import rclpy

    return rclpy.create_node(name, context=context)


def coverage(candidates, answers) -> dict:
    """Per answer (object position), how many candidates are within COVER_RADIUS_M of it (xy)."""
    near = [int((np.linalg.norm(candidates[:, :2] - np.asarray(a)[None, :2], axis=1) < COVER_RADIUS_M).sum())
            for a in answers]
    return {"candidates": int(len(candidates)), "near_each_answer": near, "covers_all": all(n > 0 for n in near)}


#: With --policy expert, how long (wall seconds) an episode's last action may take to finish
#: after the episode ended, before the next reset.
EXPERT_DRAIN_S = 10.0

#: Keys of a task's episode dict that name an instructed object (body name).
NAMED_ROLES = ("target", "top", "middle", "bottom", "first", "second", "bowl")


def run_episode(cell, policy, expert, seed: int, *, episode_id: int, max_keyframes: int, timeout_s: float,
                cloud_walls: dict, recorder=None, executed_by=None, video=None, video_path: Path | None = None):
    w = cell.world
    executed_by = executed_by or DirectResults(cell)
    ep = cell.reset(seed, publish_instruction=False)
    first_result = len(executed_by.results)
    # Results of actions received before this episode (the reset cut their motion short) are the
    # last episode's, whenever their status comes.
    started_wall = time.monotonic()

    def this_episode():
        return [r for r in executed_by.results[first_result:] if r["received_wall"] >= started_wall]

    answers = None
    if recorder is not None and len(ep.get("targets", ())) > 1:
        with w.lock:
            answers = [w.body_pose(b)[0].copy() for b in ep["targets"]]
            start_ns = cell.clock.ros_ns(w.time)
    with w.lock:
        plan = w.task.expert(w)
        # For reading failures afterwards: where the objects stood and what the expert would do.
        bodies = {b: [round(float(x), 4) for x in w.body_pose(b)[0]] for b in ep.get("colors", {})}
    plan_kfs = [[round(float(x), 4) for x in k.pos] + [k.gripper_open] for k in plan]
    if expert is not None:
        expert.new_episode(plan, ep["instruction"], episode_id, cell.clock.ros_ns(w.time))
    if video is not None:
        recorder.clear_latest()
        video.start(f"{w.task.name} {seed}: {ep['instruction']}", w.time)
    cell.robot.publish_instruction(ep["instruction"])
    t0 = w.time
    success = False
    reason = "timeout"
    while True:
        time.sleep(0.01)
        if cell.loop_error:
            raise RuntimeError("sim loop died") from cell.loop_error
        with w.lock:
            success = w.task.success(w)
            busy = w.controller.busy()
            now = w.time
        results = this_episode()
        attempts = [r for r in results if r["result"] == "executed"
                    or not (r["reason"] in ("busy", "duplicate sequence") or r["reason"].startswith("stale"))]
        if success:
            reason = "success"
            break
        if len(attempts) >= max_keyframes and not busy and not executed_by.pending():
            reason = "keyframe limit"
            break
        if expert is not None and expert.failed:
            reason = f"expert: {expert.failed}"
            break
        if expert is not None and expert.index >= len(expert.plan) and not busy and not executed_by.pending():
            reason = "plan exhausted"
            break
        if now - t0 > timeout_s:
            break
        if policy is not None and not policy.alive():
            raise RuntimeError(f"policy node exited ({policy.proc.returncode}); log: {policy.log_path}")
    if expert is not None:
        # The scripted expert sends nothing more, and the action it sent last finishes before
        # the next reset: a reset in the middle of an action (a release whose gripper is still
        # opening when the block already counts as in the bowl) left the bridge reporting it
        # done hundreds of millimetres off, and the next episode's first trajectory was then
        # stopped (path_tolerance) before the arm followed it.
        expert.halt()
        t_end = time.monotonic() + EXPERT_DRAIN_S
        while executed_by.pending() and time.monotonic() < t_end:
            time.sleep(0.01)
    results = this_episode()
    executed = [r for r in results if r["result"] == "executed"]
    lat = []
    for r in results:
        if r["reason"] in ("duplicate sequence",):
            continue
        wall = cloud_walls.get(r["stamp_ns"])
        if wall is not None:
            lat.append((r["received_wall"] - wall) * 1e3)
    extra = {}
    if video is not None:
        saved = video.save(video_path, "success" if success else f"failed: {reason}")
        extra["video"] = str(saved) if saved else None
    if answers is not None:
        first = recorder.first_after(start_ns)
        extra["coverage"] = coverage(first, answers) if first is not None else None
    return {
        **extra,
        "seed": seed,
        "instruction": ep["instruction"],
        "success": bool(success),
        "end": reason,
        "keyframes": len(executed) + (1 if executed_by.pending() else 0),
        "actions": len(results),
        "rejected": [r["reason"] for r in results if r["result"] != "executed"],
        "sim_time_s": round(now - t0, 3),
        "latency_ms": [round(x, 3) for x in lat],
        "plan": plan_kfs,
        "bodies": bodies, "top": ep.get("top"), "bottom": ep.get("bottom"), "target": ep.get("target"),
        "named": {k: ep[k] for k in NAMED_ROLES if k in ep},
        "opening": float(w.task.opening(w)) if hasattr(w.task, "opening") else None,
        **({"openings": w.task.openings(w)} if hasattr(w.task, "openings") else {}),
        "results": [{k: v for k, v in r.items()
                     if k in ("pose", "gripper_open", "result", "reason", "received_sim_time")}
                    for r in results],
    }


def evaluate(context, tasks, episodes: int, seed: int, *, policy: str = "expert", params: str = "config/sim.yaml",
             realtime_factor: float = 1.0, timeout_s: float = DEFAULT_TIMEOUT_S, max_keyframes: int | None = None,
             camera_rate_hz: float = 5.0, width: int = 128, height: int = 96, noise: bool = False,
             binary: Path = ROOT / "target" / "release" / "pdfactor", log_dir: Path = ROOT / "out" / "eval",
             domain_id: int | None = None, node_args=(), progress=print, cameras=("front",),
             camera_frame: str = "base_link", calib_error_m: float = 0.0, calib_error_deg: float = 0.0,
             calib_seed: int | None = None, executor: str = "bridge", bridge_params: str = BRIDGE_PARAMS,
             repeats: int = 1, paraphrases: str = "training", video_dir: Path | None = None,
             video_episodes: int | None = None):
    from sim.cell import SimCell, camera_specs
    from sim.cloud import DepthNoise

    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    robosuite = robosuite_run(tasks)
    if robosuite:
        if executor != "bridge":
            raise ValueError("robosuite's tasks run through the bridge only (the robosuite cell has no direct mode)")
        cameras, camera_frame = (ROBOSUITE_CAMERA,), "optical"
        if bridge_params == BRIDGE_PARAMS:
            bridge_params = ROBOSUITE_BRIDGE_PARAMS
    # Several cameras in their own frames: one cloud topic each (the cell's /<name>/points); the
    # node fuses them, the bridge takes the first camera's cloud as its obstacles.
    camera_topics = [f"/{c}/points" for c in cameras] if camera_frame == "optical" and len(cameras) > 1 else []
    node_topics = ("-p", f"topics.points:=[{','.join(camera_topics)}]") if camera_topics else ()
    bridge_topics = ("-p", f"topics.points:={camera_topics[0]}") if camera_topics else ()
    calib_seed = seed if calib_seed is None else calib_seed
    report = {"policy": policy, "executor": executor, "seed": seed, "episodes_per_task": episodes, "repeats": repeats,
              "paraphrases": paraphrases,
              "realtime_factor": realtime_factor, "cameras": list(cameras), "camera_frame": camera_frame,
              "simulator": "robosuite 1.5.2" if robosuite else "MuJoCo cell",
              "depth_noise": bool(noise),
              "calib_error": {"error_m": calib_error_m, "error_deg": calib_error_deg, "seed": calib_seed},
              "conditions": run_conditions(params if policy == "node" else None,
                                           bridge_params if executor == "bridge" else None,
                                           (*node_topics, *node_args) if policy == "node" else ()),
              "tasks": {}}
    procs = []
    proc = None
    if domain_id is None:
        domain_id = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    if policy == "node" or executor == "bridge":
        if not binary.exists():
            raise FileNotFoundError(f"{binary} not built (cargo build --release)")
    if executor == "bridge":
        # On the cell's /clock: at --realtime-factor 2 (or a sim slowed by a loaded CPU) the
        # trajectory runs in sim time, and so must the bridge's path and arrival checks.
        procs.append(PolicyProcess(binary, bridge_params, domain_id, log_dir / "pdfactor_bridge.log",
                                   ("-p", "use_sim_time:=true", *bridge_topics), command="bridge"))
    if policy == "node":
        direct = ("-p", f"topics.execution_status:={DIRECT_RESULT_TOPIC}") if executor == "direct" else ()
        proc = PolicyProcess(binary, params, domain_id, log_dir / "pdfactor_node.log",
                             (*direct, *node_topics, *node_args))
        procs.append(proc)
    last_ros_ns = 0
    # The expert numbers its episodes across the whole run, as the node does: the bridge (one per
    # run) refuses an action whose (episode, sequence) does not follow the last it took, and a
    # new task's expert starts its sequence again.
    run_episode_id = 0
    try:
        for task in tasks:
            common = dict(camera_rate_hz=camera_rate_hz, noise=DepthNoise(enabled=noise),
                          realtime_factor=realtime_factor, seed=seed, camera_frame=camera_frame,
                          calib_error_m=calib_error_m, calib_error_deg=calib_error_deg, calib_seed=calib_seed,
                          direct_mode=executor == "direct")
            world = None
            if robosuite:
                from sim.robosuite_world import RobosuiteWorld

                world = RobosuiteWorld(task, cameras=cameras, width=width, height=height, seed=seed)
                cell = SimCell(context, None, world=world, **common)
            else:
                cell = SimCell(context, task, cameras=camera_specs(cameras, width, height), **common)
            if paraphrases == "held-out":
                from sim.heldout import use_heldout

                use_heldout(cell.world.task)
            cloud_walls = {}

            def remember(stamp, wall, d=cloud_walls):
                d[stamp] = wall
                if len(d) > 2000:
                    for k in list(d)[:1000]:
                        del d[k]

            cell.camera.listeners.append(remember)
            # One cell per task, one /clock for the run: ROS time never goes back between cells.
            cell.clock.epoch_ns = max(cell.clock.epoch_ns, last_ros_ns + 100_000_000)
            expert = None
            recorder = None
            if policy == "node" or video_dir is not None:
                recorder = CandidateRecorder(context)
                cell.add_node(recorder.node)
            video = None
            if video_dir is not None:
                from sim.video import EpisodeVideo

                video = EpisodeVideo(cell.world.config.cameras[0], lambda r=recorder: r.latest)
                cell.on_chunk.append(video.on_chunk)
            if policy == "expert":
                from sim.expert_node import ExpertPolicyNode

                stream = cell.camera.streams[0]  # the expert answers the first camera's clouds
                expert = ExpertPolicyNode(context, cloud_topic=stream.topic, cloud_frame=stream.frame_id,
                                          result_topic=BRIDGE_STATUS_TOPIC if executor == "bridge"
                                          else DIRECT_RESULT_TOPIC)
                cell.add_node(expert.node)
            executed_by = DirectResults(cell)
            if executor == "bridge":
                executed_by = BridgeResults(context, cell)
                cell.add_node(executed_by.node)
            cell.start()
            time.sleep(0.5)  # discovery
            if executor == "bridge":
                wait_for_bridge(executed_by, procs[0])
                if camera_frame == "optical":
                    wait_for_transform(procs[0], cell.camera.streams[0].frame_id)
            if proc is not None:
                wait_for_policy(cell, proc)
            rows = []
            try:
                mk = max_keyframes or cell.world.task.max_keyframes
                # Numbered by the task's place among all tasks, not in `tasks`: a --tasks subset
                # runs the same episodes as the full evaluation does for those tasks.
                for rep in range(repeats):
                    for e in range(episodes):
                        s = episode_seed(seed, task, e)
                        filmed = video is not None and (video_episodes is None or e < video_episodes) and rep == 0
                        r = run_episode(cell, proc, expert, s, episode_id=run_episode_id, max_keyframes=mk,
                                        timeout_s=timeout_s,
                                        cloud_walls=cloud_walls, recorder=recorder if policy == "node" or filmed
                                        else None, executed_by=executed_by, video=video if filmed else None,
                                        video_path=Path(video_dir) / f"{task}_{s}.gif" if filmed else None)
                        run_episode_id += 1
                        r["repeat"] = rep
                        rows.append(r)
                        again = f" run {rep + 1}/{repeats}" if repeats > 1 else ""
                        progress(f"{task:16s} ep {e:3d} seed {s:8d}{again} {'OK  ' if r['success'] else 'FAIL'} "
                                 f"kf {r['keyframes']:2d} {r['sim_time_s']:6.1f}s  {r['end']}  '{r['instruction']}'")
            finally:
                cell.stop()
                last_ros_ns = cell.clock.ros_ns(cell.world.time)
                if world is not None:
                    world.close()
                if expert is not None:
                    expert.destroy()
                if recorder is not None:
                    recorder.node.destroy_node()
                if isinstance(executed_by, BridgeResults):
                    executed_by.node.destroy_node()
            lat = [x for r in rows for x in r["latency_ms"]]
            wins = sum(bool(r["success"]) for r in rows)
            report["tasks"][task] = {
                "episodes": len(rows),
                "successes": wins,
                "success_rate": wins / len(rows) if rows else 0.0,
                "success_ci95": list(wilson_interval(wins, len(rows))),
                "keyframes_per_episode": float(np.mean([r["keyframes"] for r in rows])) if rows else 0.0,
                "latency_ms_median": percentile(lat, 50),
                "latency_ms_p90": percentile(lat, 90),
                "episodes_detail": rows,
            }
            cov = [r["coverage"] for r in rows if "coverage" in r]
            if cov:
                # First action of each episode of a multi-answer task: do the candidates cover every answer?
                report["tasks"][task]["candidates_cover_all_answers"] = float(
                    np.mean([bool(c and c["covers_all"]) for c in cov]))
    finally:
        for p in reversed(procs):
            p.stop()
    rates = [t["success_rate"] for t in report["tasks"].values()]
    report["mean_success_rate"] = float(np.mean(rates)) if rates else 0.0
    report["mean_success_ci95"] = list(
        mean_rate_interval([(t["successes"], t["episodes"]) for t in report["tasks"].values()]))
    if repeats > 1:
        # The same episodes run again: how far apart the runs' means land (the sim's timing and
        # the node's scheduling differ between runs; scenes and sampling seeds do not).
        by_run = [float(np.mean([np.mean([r["success"] for r in t["episodes_detail"] if r["repeat"] == k])
                                 for t in report["tasks"].values()])) for k in range(repeats)]
        report["mean_success_rate_by_run"] = by_run
        report["rerun_spread"] = max(by_run) - min(by_run)
    return report


def format_table(report) -> str:
    noise = "on" if report.get("depth_noise") else "off"
    lines = [f"policy: {report['policy']}   executor: {report.get('executor', 'direct')}   seed: {report['seed']}   "
             f"episodes/task: {report['episodes_per_task']}   depth noise: {noise}",
             f"{'task':18s} {'success':>8s} {'95% interval':>14s} {'kf/ep':>6s} "
             f"{'lat med ms':>11s} {'lat p90 ms':>11s}"]
    fmt = lambda v: f"{v:11.1f}" if v is not None else f"{'-':>11s}"  # noqa: E731
    ci = lambda c: f"{c[0] * 100:5.1f}–{c[1] * 100:5.1f}%" if c else f"{'-':>13s}"  # noqa: E731
    for name, t in report["tasks"].items():
        lines.append(f"{name:18s} {t['success_rate'] * 100:7.1f}% {ci(t.get('success_ci95')):>14s} "
                     f"{t['keyframes_per_episode']:6.2f} {fmt(t['latency_ms_median'])} {fmt(t['latency_ms_p90'])}")
    lines.append(f"{'mean':18s} {report['mean_success_rate'] * 100:7.1f}% {ci(report.get('mean_success_ci95')):>14s}")
    if report.get("mean_success_rate_by_run"):
        runs = ", ".join(f"{m * 100:.1f}%" for m in report["mean_success_rate_by_run"])
        lines.append(f"the same episodes run {report['repeats']} times: mean {runs} "
                     f"(spread {report['rerun_spread'] * 100:.1f} points)")
    for name, t in report["tasks"].items():
        if "candidates_cover_all_answers" in t:
            lines.append(f"{name}: the first action's candidates cover every valid answer in "
                         f"{t['candidates_cover_all_answers'] * 100:.0f}% of episodes "
                         f"(a candidate within {COVER_RADIUS_M * 100:.0f} cm of each answer object)")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=sorted(BASE_TASKS), choices=sorted(TASKS) + sorted(ROBOSUITE_TASKS),
                    help="default: the five base tasks the shipped policy is trained on; robosuite_* run in the "
                         "robosuite cell (its camera in the optical frame, config/robosuite_bridge.yaml)")
    ap.add_argument("--episodes", type=int, default=25)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--policy", choices=("expert", "node"), default="expert")
    ap.add_argument("--executor", choices=EXECUTORS, default="bridge",
                    help="who executes the actions: the planner bridge (as on a real cell) or the robot's direct mode")
    ap.add_argument("--bridge-params", default=BRIDGE_PARAMS, help="pdfactor bridge params (with --executor bridge)")
    ap.add_argument("--repeat", type=int, default=1, help="run the same episodes this many times (rerun spread)")
    ap.add_argument("--video", default=None, metavar="DIR",
                    help="write each episode as an animated GIF (first camera, 320x240, the chosen target and "
                         "the sampled candidates drawn in) to DIR/<task>_<seed>.gif")
    ap.add_argument("--video-episodes", type=int, default=None, metavar="N",
                    help="with --video: only the first N episodes of each task")
    ap.add_argument("--dataset", action="append", default=[], metavar="DIR",
                    help="a training or validation dataset (pdfactor extract's output); refuses to run when an "
                         "evaluation scene is one of its scenes (repeatable)")
    ap.add_argument("--paraphrases", choices=("training", "held-out"), default="training",
                    help="instruction wordings: the training templates, or held-out ones (scripts/sim/heldout.py)")
    ap.add_argument("--params", default="config/sim.yaml", help="pdfactor node params (with --policy node)")
    ap.add_argument("--binary", default=str(ROOT / "target" / "release" / "pdfactor"))
    ap.add_argument("--node-arg", action="append", default=[], help="extra argument for the pdfactor node")
    ap.add_argument("--json", default=str(ROOT / "out" / "eval.json"), help="where to write the JSON report")
    ap.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, help="episode timeout, sim seconds")
    ap.add_argument("--max-keyframes", type=int, default=None)
    ap.add_argument("--realtime-factor", type=float, default=None,
                    help="sim speed vs wall clock (default 1; --policy expert may go faster)")
    ap.add_argument("--camera-rate", type=float, default=5.0)
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--noise", action="store_true", help="Kinect-like depth noise and dropout")
    add_camera_args(ap)
    ap.add_argument("--log-dir", default=str(ROOT / "out" / "eval"), help="where the node's log goes (--policy node)")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    cam = camera_options(ap, a)
    calib = cam["calibration"]
    checked = refuse_seen_scenes(a.tasks, a.episodes, a.seed, a.dataset) if a.dataset else None

    import rclpy

    os.environ.setdefault("ROS_DISTRO", "jazzy")
    domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        rep = evaluate(ctx, a.tasks, a.episodes, a.seed, policy=a.policy, params=a.params,
                       realtime_factor=a.realtime_factor or 1.0, timeout_s=a.timeout, max_keyframes=a.max_keyframes,
                       camera_rate_hz=a.camera_rate, width=a.width, height=a.height, noise=a.noise,
                       binary=Path(a.binary), log_dir=Path(a.log_dir), domain_id=domain, node_args=tuple(a.node_arg),
                       progress=(lambda *_: None) if a.quiet else print, cameras=[c.name for c in cam["cameras"]],
                       camera_frame=cam["camera_frame"], calib_error_m=calib.error_m, calib_error_deg=calib.error_deg,
                       calib_seed=calib.seed, executor=a.executor, bridge_params=a.bridge_params,
                       repeats=max(1, a.repeat), paraphrases=a.paraphrases,
                       video_dir=Path(a.video) if a.video else None, video_episodes=a.video_episodes)
    finally:
        ctx.try_shutdown()
    if checked:
        rep["conditions"]["disjoint_from"] = checked
    print(format_table(rep))
    videos = [e["video"] for t in rep["tasks"].values() for e in t["episodes_detail"] if e.get("video")]
    if videos:
        print(f"videos ({len(videos)}): {', '.join(videos)}")
    if a.json:
        p = Path(a.json)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(rep, indent=1))
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
