"""camera → node → bridge → fake robot, as on the real cell: the shipped trained policy
(config/sim.yaml) runs in `pdfactor node`, `pdfactor bridge` (config/sim_bridge.yaml) turns its
actions into JointTrajectory + gripper commands, and the simulated cell executes only those
(no direct execution of /pdfactor/action). Over real rclpy/FastDDS and the release binary.

What must hold: every action gets a final bridge status; each one the bridge executed put the
simulated TCP on the action's pose (2°, and within what the bridge's per-joint goal tolerance
allows at that arm pose, at most 1 cm); every trajectory on the controller topic belongs to
an action the bridge accepted; and the loop closes: the node's next action answers a cloud taken
after the bridge finished moving the arm for the previous one. Task success is measured by
scripts/evaluate.py, not asserted here (a single episode cannot bound a success rate).
"""
from __future__ import annotations

import math
import os
import threading
import time

import numpy as np
import pytest
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

import sim  # noqa: F401  (MUJOCO_GL before mujoco)
import mujoco
from sim.cell import SimCell

from conftest import BINARY, ENV_SH, ROOT, NodeProcess, wait_locked

REL = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=100)
TRAJ_TOPIC = "/scaled_joint_trajectory_controller/joint_trajectory"
# An evaluation scene (scripts/evaluate.py --seed 1, its second), not a training one. This test is
# about the bridge carrying out what the policy decides, so it takes a scene the shipped policy
# opens under evaluate.py's executor too: the first, 100003, is one of the 2 of those 25 it fails
# (its approach stops 4 cm short of the handle there as well). The success rate is evaluate.py's.
TASK, SEED = "open_drawer", 100004
# Executed actions wanted: above the handle and the grasp (descends past the drawer front 5 mm
# away). The pull that follows opens the drawer; it counts as `done`, or it ends at the drawer's
# end stop short of a goal set past it (stopped by the `duration` check, duration x
# duration_scaling + execution.arrival_timeout_s after it was sent; an `arrival` failure when the
# controller reports success short of the goal): either way the drawer must open.
WANT_DONE = 2
PULLED_M = 0.05
# The bridge reports `done` when every joint is within execution.goal_tolerance_rad of the goal
# (its default; config/sim_bridge.yaml keeps it). At a TCP-Jacobian column norm ‖J_j‖ per joint,
# that allows up to tol·Σ‖J_j‖ of TCP error, plus 1 mm of slack: Σ‖J_j‖ is 2.4–2.6 m at this
# scene's poses (12–13 mm), so there the 1 cm cap is the bound that applies.
GOAL_TOL_RAD = 0.005


class LoopObserver:
    """Records the node's actions, the bridge's statuses (with the simulated TCP and sim time at
    each `done`) and every trajectory sent to the controller."""

    def __init__(self, context, cell):
        from pdfactor_msgs.msg import KeyframeAction, PolicyStatus
        from std_msgs.msg import String
        from trajectory_msgs.msg import JointTrajectory

        self.cell = cell
        self.node = Node("closed_loop_observer", context=context)
        self.lock = threading.Lock()
        self.actions, self.statuses, self.trajectories, self.node_statuses = [], [], [], []
        self.action_rx = {}  # sequence -> monotonic receipt time
        self.node.create_subscription(KeyframeAction, "/pdfactor/action", self._on_action, REL)
        self.node.create_subscription(String, "/pdfactor/bridge_status", self._on_status, REL)
        self.node.create_subscription(JointTrajectory, TRAJ_TOPIC, self._on_traj, REL)
        self.node.create_subscription(PolicyStatus, "/pdfactor/status", self._on_node_status, REL)

    def _on_action(self, m):
        with self.lock:
            self.actions.append(m)
            self.action_rx[m.sequence] = time.monotonic()

    def _on_status(self, m):
        import json

        s = json.loads(m.data)
        s["_rx"] = time.monotonic()
        if s.get("state") == "executing":
            with self.cell.world.lock:
                s["_exec_ns"] = self.cell.clock.ros_ns(self.cell.world.time)
        if s.get("state") == "done" or s.get("check") in ("arrival", "duration"):
            w = self.cell.world
            with w.lock:
                p, q = w.tcp_pose_xyzw()
                s["_tcp"] = (np.asarray(p), np.asarray(q))
                jacp = np.zeros((3, w.model.nv))
                mujoco.mj_jacSite(w.model, w.data, jacp, None, w.tcp_site)
                s["_lever_m"] = float(np.linalg.norm(jacp[:, w.arm_dadr], axis=0).sum())
                s["_finger"] = float(w.finger_q())
                s["_opening"] = float(w.task.opening(w))
                s["_done_ns"] = self.cell.clock.ros_ns(w.time)
        with self.lock:
            self.statuses.append(s)

    def _on_traj(self, m):
        with self.lock:
            self.trajectories.append(m)

    def _on_node_status(self, m):
        with self.lock:
            self.node_statuses.append(m)

    def wait(self, pred, timeout):
        return wait_locked(self.lock, lambda: pred(self), timeout, period=0.05)

    def opening(self) -> float:
        """The drawer's opening now (m)."""
        w = self.cell.world
        with w.lock:
            return float(w.task.opening(w))

    def final(self):
        return {s["sequence"]: s for s in self.statuses if s.get("state") in ("done", "failed")}


def stamp_ns(t) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def quat_angle_deg(a, b):
    d = abs(float(np.dot(np.asarray(a), np.asarray(b))))
    return math.degrees(2 * math.acos(min(1.0, d)))


@pytest.mark.timeout(420)
def test_trained_node_drives_the_simulated_arm_through_the_bridge(rclpy_context, ros_domain_id, tmp_path):
    if not BINARY.exists():
        msg = f"{BINARY} not built (cargo build --release)"
        if os.environ.get("PDFACTOR_REQUIRE_BINARY"):
            pytest.fail(msg)
        pytest.skip(msg)
    cell = SimCell(rclpy_context, TASK, direct_mode=False, seed=SEED)
    obs = LoopObserver(rclpy_context, cell)
    cell.add_node(obs.node)
    cell.start()
    procs = []
    try:
        cell.reset(seed=SEED, publish_instruction=False)
        env = dict(os.environ)
        env.update(ENV_SH)
        env["ROS_DOMAIN_ID"] = str(ros_domain_id)
        assert "goal_tolerance_rad" not in (ROOT / "config" / "sim_bridge.yaml").read_text(), \
            "GOAL_TOL_RAD assumes the default"
        bridge = NodeProcess([str(BINARY), "bridge", "--params", str(ROOT / "config" / "sim_bridge.yaml")], env,
                             tmp_path / "bridge.log")
        procs.append(bridge)
        # The shipped sim params (the node waits for the bridge's status of each action,
        # topics.execution_status's default) with 10 sampling steps instead of 40: this scene's outcome was
        # characterised with 10; with 40 its grasp is bimodal (the arm ends blocked by the drawer
        # front in about half of the runs, one action executed), which says nothing about the bridge.
        shipped = (ROOT / "config" / "sim.yaml").read_text()
        assert "execution_status" not in shipped and "steps: 40" in shipped
        params = tmp_path / "sim_steps10.yaml"
        params.write_text(shipped.replace("steps: 40", "steps: 10"))
        node = NodeProcess([str(BINARY), "node", "--params", str(params)], env, tmp_path / "node.log")
        procs.append(node)
        logs = lambda: f"--- node\n{node.log_text()[-3000:]}\n--- bridge\n{bridge.log_text()[-3000:]}"  # noqa: E731
        assert obs.wait(lambda o: any(s["state"] == "idle" for s in o.statuses), 30), f"no bridge status\n{logs()}"
        assert obs.wait(lambda o: len(o.node_statuses) > 0, 30), f"no node status\n{logs()}"
        node.wait_for_log("proprioception: URDF", timeout=5)
        time.sleep(1.0)  # the node's instruction subscription is matched by now
        cell.reset(seed=SEED, publish_instruction=True)

        obs.wait(lambda o: sum(s["state"] == "done" for s in o.final().values()) >= WANT_DONE + 1
                 or o.opening() > PULLED_M, 150)
        # No new actions from here; the bridge must give each one it has a final status (one
        # replaced while waiting: `superseded`; one whose arm gets stuck: `duration`, after
        # execution.arrival_timeout_s, 20 s in the sim, plus the trajectory's scaled duration).
        node.stop()
        obs.wait(lambda o: all(a.sequence in o.final() for a in o.actions), 120)
        time.sleep(0.5)
        with obs.lock:
            actions, final = list(obs.actions), obs.final()
            statuses, trajectories = list(obs.statuses), list(obs.trajectories)
        assert actions, f"the node published no action\n{logs()}"
        assert not any(a.untrained for a in actions)
        done = [final[a.sequence] for a in actions if a.sequence in final and final[a.sequence]["state"] == "done"]
        assert len(done) >= WANT_DONE, f"{len(done)} actions executed; finals {list(final.values())}\n{logs()}"

        by_seq = {a.sequence: a for a in actions}
        errors = []
        for s in done:
            a = by_seq[s["sequence"]]
            p, q = s["_tcp"]
            goal = np.array([a.pose.position.x, a.pose.position.y, a.pose.position.z])
            goal_q = (a.pose.orientation.x, a.pose.orientation.y, a.pose.orientation.z, a.pose.orientation.w)
            dt_mm, dr_deg = 1e3 * float(np.linalg.norm(p - goal)), quat_angle_deg(q, goal_q)
            errors.append((round(dt_mm, 2), round(dr_deg, 3)))
            bound_mm = min(10.0, 1e3 * GOAL_TOL_RAD * s["_lever_m"] + 1.0)
            assert dt_mm <= bound_mm and dr_deg <= 2.0, \
                f"action {a.sequence}: TCP off by {dt_mm:.2f} mm (bound {bound_mm:.1f}) / {dr_deg:.2f}° at done"
            if a.gripper_open:
                assert s["_finger"] < 0.1, \
                    f"action {a.sequence} asked for an open gripper: finger_joint {s['_finger']:.3f}"

        # Only accepted actions reach the controller: one trajectory per `executing` status, plus
        # the one-point hold of each motion the bridge stopped (an arm stuck against the drawer
        # front is stopped by the `duration` check).
        executing = [s for s in statuses if s["state"] == "executing"]
        holds = [s for s in final.values() if s.get("stopped_by") == "hold_trajectory"]
        assert len(trajectories) == len(executing) + len(holds), \
            (len(trajectories), [s["sequence"] for s in executing], holds)
        failed = [s for s in final.values() if s["state"] == "failed"]
        assert all(a.sequence in final for a in actions), \
            f"actions without a final status: {[a.sequence for a in actions if a.sequence not in final]}"
        for s in failed:
            assert s.get("check"), f"a failure without the failed check: {s}"
            # Only an arrival failure or a stop of the moving arm comes after the trajectory was sent.
            after_sending = s["check"] in ("arrival", "duration", "path_tolerance", "scene", "joint_states_stale")
            assert any(e["sequence"] == s["sequence"] for e in executing) == after_sending, s

        order = sorted(actions, key=lambda a: a.sequence)
        # The node waits for the bridge: each action comes after the previous one's final status
        # (so the bridge never has to drop one that arrived while another ran).
        assert not [s for s in final.values() if s.get("check") == "superseded"], list(final.values())
        for prev, nxt in zip(order, order[1:]):
            assert prev.sequence in final, f"action {nxt.sequence} came while action {prev.sequence} had no result"
            assert obs.action_rx[nxt.sequence] > final[prev.sequence]["_rx"], \
                f"action {nxt.sequence} came before action {prev.sequence}'s final status"

        # The loop closes: an action after an executed motion answers a cloud taken after that
        # motion's trajectory ended (the node waited for the arm to come to rest).
        exec_at = {e["sequence"]: e for e in executing}
        closed = 0
        for prev, nxt in zip(order, order[1:]):
            e = exec_at.get(prev.sequence)
            if e is not None and final.get(prev.sequence, {}).get("state") == "done":
                arrival_ns = e["_exec_ns"] + int(1e9 * e["duration_s"])
                assert stamp_ns(nxt.header.stamp) >= arrival_ns - 50_000_000, (
                    f"action {nxt.sequence} answers a cloud taken "
                    f"{1e-9 * (arrival_ns - stamp_ns(nxt.header.stamp)):.2f} s "
                    f"before action {prev.sequence}'s trajectory ended")
                closed += 1
        assert closed >= 1, "no action followed an executed motion"
        # The grasp and the pull moved the drawer: the gripper closed on the handle (a contact
        # motion past the drawer front) and dragged it out.
        arrival = [s for s in final.values() if s.get("check") in ("arrival", "duration")]
        opening = max(s["_opening"] for s in done + arrival)
        assert opening > PULLED_M, f"the drawer opened {100 * opening:.1f} cm after {len(done)} executed actions"
        with cell.world.lock:
            success = bool(cell.world.task.success(cell.world))
        print(f"closed loop {TASK} seed {SEED}: {len(actions)} actions, {len(done)} executed, {len(failed)} refused "
              f"({[s['check'] for s in failed]}), TCP error at done (mm, deg) {errors}, "
              f"drawer opened {100 * opening:.1f} cm, task success {success}")
    finally:
        for p in procs:
            p.stop()
        cell.stop()
