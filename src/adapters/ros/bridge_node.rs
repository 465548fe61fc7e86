//! `pdfactor bridge`: DDS wiring around `bridge::BridgeCore`.
//!
//! Threads as in the node: the DDS thread runs the spinner and stores the newest joint state
//! and cloud and keeps the newest action; the worker takes one action at a time through
//! check → plan → time → publish the JointTrajectory → wait for arrival (joint states within
//! the goal tolerance) → gripper command, publishing a JSON status (std_msgs/String) at each
//! step: `planning`, `executing`, `gripper`, `done`, or `failed` with the reason, plus `idle`
//! once a second while nothing happens.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration as StdDuration, Instant};

use futures::StreamExt;
use ros2_client::qos::{Durability, History, Reliability, WhenFull};

use super::dds::{
    context_from_env, create_topic, reliable_qos, sensor_qos, spawn_dds_thread, topic_name,
    DdsError, DdsTask,
};
use ros2_client::action::{ActionClient, ActionClientQosPolicies};
use ros2_client::action_msgs::GoalStatusEnum;
use ros2_client::{
    ActionTypeName, Node, NodeName, NodeOptions, Publisher, QosProfile, ServiceMapping,
};
use serde_json::json;
use thiserror::Error;
use tracing::{info, warn};

use crate::core::kinematics::arm::ArmModel;
use crate::core::kinematics::ur::{arm_joints, UR_JOINT_NAMES};
use crate::core::planning::scene::RobotShapes;
use crate::core::planning::timing::MotionLimits;
use crate::logic::bridge::params::BridgeParams;
use crate::logic::bridge::{BridgeCore, Execution, Target};

use crate::msgs::control::{
    duration_from_secs, Float64, FollowJointTrajectoryFeedback, FollowJointTrajectoryGoal,
    FollowJointTrajectoryResult, JointTolerance, JointTrajectory, JointTrajectoryPoint,
};
use crate::msgs::convert::cloud_from_msg;
use crate::msgs::{Header, JointState, KeyframeAction, PointCloud2, StringMsg};

#[derive(Debug, Error)]
pub enum BridgeNodeError {
    #[error(transparent)]
    Dds(#[from] DdsError),
    #[error("robot.urdf is empty: the planner needs the robot's collision geometry")]
    NoUrdf,
    #[error(transparent)]
    Arm(#[from] crate::core::kinematics::arm::ArmModelError),
    #[error(transparent)]
    Params(#[from] crate::logic::node::params::ParamError),
}

#[derive(Default)]
struct Inbox {
    joints: Option<([f64; 6], Option<f64>, Instant)>,
    cloud: Option<(Arc<PointCloud2>, Instant)>,
    /// The newest action not yet started. One that arrives while another waits replaces it:
    /// both were decided from the same unmoved arm, and the newer saw the fresher scene
    /// (executing both would take the same next keyframe twice).
    pending: Option<KeyframeAction>,
    /// `(replaced, by)` sequences not yet reported.
    superseded: Vec<(u64, u64)>,
}

struct Shared {
    inbox: Mutex<Inbox>,
    wake: Condvar,
}

impl Shared {
    fn with<R>(&self, f: impl FnOnce(&mut Inbox) -> R) -> R {
        let mut g = self.inbox.lock().unwrap_or_else(|e| e.into_inner());
        let r = f(&mut g);
        drop(g);
        self.wake.notify_one();
        r
    }
}

/// Builds the ROS-free core from the parameters (loads the URDF).
pub fn build_core(p: &BridgeParams) -> Result<BridgeCore, BridgeNodeError> {
    if p.robot_urdf.trim().is_empty() {
        return Err(BridgeNodeError::NoUrdf);
    }
    // Loading checks that the URDF's tcp link is the TCP the checks and IK use.
    let arm = ArmModel::from_params(&p.robot_model, p.tcp_offset_z, &p.robot_urdf)?;
    let urdf = arm.description().cloned().ok_or(BridgeNodeError::NoUrdf)?;
    let kinematics = arm.closed_form;
    let mut safety = p.safety_config();
    safety.limits = arm.limits();
    let planner = p.planner_config(arm.limits());
    Ok(BridgeCore {
        kinematics,
        robot: RobotShapes::new(urdf),
        safety,
        bounds: p.scene_bounds()?,
        scene: p.scene_config(),
        planner,
        limits: MotionLimits::ur(p.velocity_scale, p.acceleration),
        sample_period_s: p.sample_period_s,
    })
}

/// Runs the bridge until `shutdown` becomes true.
pub fn run_bridge(params: BridgeParams, shutdown: Arc<AtomicBool>) -> Result<(), BridgeNodeError> {
    let core = build_core(&params)?;
    let (context, domain_id) = context_from_env()?;
    let node_name = NodeName::new("/", "pdfactor_bridge")
        .map_err(|source| DdsError::NodeName { name: "pdfactor_bridge".into(), source })?;
    let mut node = context
        .new_node(node_name, NodeOptions::new().enable_rosout(true))
        .map_err(|e| DdsError::create("the node", e))?;
    let t_action = create_topic::<KeyframeAction>(&node, &params.topic_action, &reliable_qos(10))?;
    let t_joints = create_topic::<JointState>(&node, &params.topic_joint_states, &sensor_qos())?;
    let t_points = create_topic::<PointCloud2>(&node, &params.topic_points, &sensor_qos())?;
    let t_grip = create_topic::<Float64>(&node, &params.topic_gripper_command, &reliable_qos(10))?;
    let t_status = create_topic::<StringMsg>(&node, &params.topic_status, &reliable_qos(10))?;
    let sub_action = node
        .create_subscription::<KeyframeAction>(&t_action, Some(reliable_qos(10)))
        .map_err(|e| DdsError::create("action", e))?;
    let sub_joints = node
        .create_subscription::<JointState>(&t_joints, Some(sensor_qos()))
        .map_err(|e| DdsError::create("joint_states", e))?;
    let sub_points = node
        .create_subscription::<PointCloud2>(&t_points, Some(sensor_qos()))
        .map_err(|e| DdsError::create("points", e))?;
    // One way to the controller: the topic, or the action (then nothing on the topic).
    let (trajectory, follow) = if params.interface == "action" {
        // Services and feedback are volatile in ROS 2; only the status topic is transient local.
        let qos = QosProfile::publisher_default()
            .reliability(Reliability::Reliable {
                when_full: WhenFull::Wait(StdDuration::from_millis(100)),
            })
            .durability(Durability::Volatile)
            .history(History::KeepLast { depth: 10 });
        let policies = ActionClientQosPolicies {
            goal_service: qos.clone(),
            result_service: qos.clone(),
            cancel_service: qos.clone(),
            feedback_subscription: qos.clone(),
            status_subscription: qos.clone().durability(Durability::TransientLocal),
        };
        let client = node
            .create_action_client::<FollowJointTrajectoryGoal, FollowJointTrajectoryResult, FollowJointTrajectoryFeedback>(
                ServiceMapping::Enhanced,
                &topic_name(&params.topic_follow_joint_trajectory)?,
                &ActionTypeName::new("control_msgs", "FollowJointTrajectory"),
                policies,
            )
            .map_err(|e| DdsError::create("follow_joint_trajectory action client", e))?;
        (None, Some(client))
    } else {
        let t_traj =
            create_topic::<JointTrajectory>(&node, &params.topic_trajectory, &reliable_qos(10))?;
        (
            Some(
                node.create_publisher(&t_traj, Some(reliable_qos(10)))
                    .map_err(|e| DdsError::create("trajectory", e))?,
            ),
            None,
        )
    };
    let out = Outputs {
        trajectory,
        follow,
        gripper: node
            .create_publisher(&t_grip, Some(reliable_qos(10)))
            .map_err(|e| DdsError::create("gripper", e))?,
        status: node
            .create_publisher(&t_status, Some(reliable_qos(10)))
            .map_err(|e| DdsError::create("status", e))?,
    };
    let shared = Arc::new(Shared { inbox: Mutex::new(Inbox::default()), wake: Condvar::new() });
    let spinner = node.spinner().map_err(|e| DdsError::create("spinner", e))?;
    let rx = shared.clone();
    let gripper_joint = params.gripper_joint.clone();
    spawn_dds_thread("bridge-dds", spinner, move || {
        let mut tasks: Vec<DdsTask> = Vec::new();
        let s = rx.clone();
        tasks.push(Box::pin(async move {
            let mut stream = std::pin::pin!(sub_action.async_stream());
            while let Some(r) = stream.next().await {
                match r {
                    Ok((msg, _)) => s.with(|i| {
                        if let Some(old) = i.pending.replace(msg) {
                            let by = i.pending.as_ref().map_or(0, |m| m.sequence);
                            i.superseded.push((old.sequence, by));
                        }
                    }),
                    Err(e) => warn!("action: {e}"),
                }
            }
        }));
        let s = rx.clone();
        tasks.push(Box::pin(async move {
            let mut stream = std::pin::pin!(sub_joints.async_stream());
            while let Some(r) = stream.next().await {
                let Ok((msg, _)) = r else { continue };
                let finger = msg
                    .name
                    .iter()
                    .position(|n| !gripper_joint.is_empty() && n == &gripper_joint)
                    .and_then(|k| msg.position.get(k).copied())
                    .filter(|v| v.is_finite());
                if let Ok(q) = arm_joints(&msg.name, &msg.position) {
                    s.with(|i| i.joints = Some((q, finger, Instant::now())));
                }
            }
        }));
        let s = rx.clone();
        tasks.push(Box::pin(async move {
            let mut stream = std::pin::pin!(sub_points.async_stream());
            while let Some(r) = stream.next().await {
                if let Ok((msg, _)) = r {
                    s.with(|i| i.cloud = Some((Arc::new(msg), Instant::now())));
                }
            }
        }));
        tasks
    })?;
    let to = if params.interface == "action" {
        format!("action {}", params.topic_follow_joint_trajectory)
    } else {
        params.topic_trajectory.clone()
    };
    info!(domain_id, urdf = %params.robot_urdf, "pdfactor bridge up: {} -> {to}", params.topic_action);
    let mut worker = Worker {
        params,
        core,
        out,
        last_idle: Instant::now() - StdDuration::from_secs(10),
        last_motion_end: None,
    };
    worker.run(&shared, &shutdown, &node);
    drop(node);
    Ok(())
}

type FollowJointTrajectoryClient = ActionClient<
    FollowJointTrajectoryGoal,
    FollowJointTrajectoryResult,
    FollowJointTrajectoryFeedback,
>;

struct Outputs {
    /// execution.interface topic.
    trajectory: Option<Publisher<JointTrajectory>>,
    /// execution.interface action.
    follow: Option<FollowJointTrajectoryClient>,
    gripper: Publisher<Float64>,
    status: Publisher<StringMsg>,
}

struct Worker {
    params: BridgeParams,
    core: BridgeCore,
    out: Outputs,
    last_idle: Instant,
    /// When the last trajectory (or gripper motion) ended.
    last_motion_end: Option<Instant>,
}

/// Why an action ended without `done`: (reason class, message).
type Failure = (String, String);

impl Worker {
    fn status(&self, state: &str, sequence: u64, fields: serde_json::Value) {
        let mut v = json!({ "state": state, "sequence": sequence });
        if let (Some(obj), serde_json::Value::Object(extra)) = (v.as_object_mut(), fields) {
            obj.extend(extra);
        }
        if let Err(e) = self.out.status.publish(StringMsg { data: v.to_string() }) {
            warn!("status publish failed: {e}");
        }
    }

    fn run(&mut self, shared: &Shared, shutdown: &AtomicBool, node: &Node) {
        while !shutdown.load(Ordering::SeqCst) {
            let (action, superseded) = {
                let mut g = shared.inbox.lock().unwrap_or_else(|e| e.into_inner());
                if g.pending.is_none() && g.superseded.is_empty() {
                    g = shared
                        .wake
                        .wait_timeout(g, StdDuration::from_millis(100))
                        .unwrap_or_else(|e| e.into_inner())
                        .0;
                }
                (g.pending.take(), std::mem::take(&mut g.superseded))
            };
            for (seq, by) in superseded {
                let reason = format!("not executed: action {by} arrived before it was started");
                warn!(sequence = seq, "{reason}");
                self.status("failed", seq, json!({ "check": "superseded", "reason": reason }));
            }
            let Some(action) = action else {
                if self.last_idle.elapsed() >= StdDuration::from_secs(1) {
                    self.status("idle", 0, json!({ "reason": "waiting for actions" }));
                    self.last_idle = Instant::now();
                }
                continue;
            };
            let seq = action.sequence;
            match self.execute(&action, shared, shutdown, node) {
                Ok(done) => {
                    info!(sequence = seq, "done: {done}");
                    self.status("done", seq, done);
                }
                Err((class, reason)) => {
                    warn!(sequence = seq, "failed ({class}): {reason}");
                    self.status("failed", seq, json!({ "check": class, "reason": reason }));
                }
            }
            self.last_idle = Instant::now();
        }
        info!("shutting down");
    }

    fn execute(
        &mut self,
        a: &KeyframeAction,
        shared: &Shared,
        shutdown: &AtomicBool,
        node: &Node,
    ) -> Result<serde_json::Value, Failure> {
        let seq = a.sequence;
        let fail = |class: &str, reason: String| -> Failure { (class.to_string(), reason) };
        if a.untrained && !self.params.execute_untrained {
            return Err(fail(
                "untrained",
                "the action comes from an untrained policy (execution.execute_untrained is false)"
                    .into(),
            ));
        }
        if a.header.frame_id != self.params.base_frame {
            return Err(fail(
                "frame",
                format!("action frame '{}' is not {}", a.header.frame_id, self.params.base_frame),
            ));
        }
        let cloud = self.settled_cloud(shared, shutdown);
        let joints = shared.with(|i| i.joints);
        let joint_timeout = StdDuration::from_secs_f64(self.params.joint_states_timeout_s);
        let Some((q_now, finger, _)) = joints.filter(|(_, _, t)| t.elapsed() <= joint_timeout)
        else {
            return Err(fail("joint_states", "no fresh joint states".into()));
        };
        let xyz = match cloud {
            Some(msg) => {
                cloud_from_msg(&msg, &self.params.base_frame)
                    .map_err(|e| fail("cloud", format!("point cloud rejected: {e}")))?
                    .xyz
            }
            None if self.params.safety_check_collision || a.collision_avoidance => {
                return Err(fail("cloud", "no fresh point cloud for the collision checks".into()));
            }
            None => Vec::new(),
        };
        let p = &a.pose;
        let target = Target {
            position: [p.position.x, p.position.y, p.position.z],
            orientation_xyzw: [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w],
            gripper_open: a.gripper_open,
            collision_avoidance: a.collision_avoidance,
        };
        self.status(
            "planning",
            seq,
            json!({ "reason": format!("collision_avoidance {}", a.collision_avoidance) }),
        );
        let t_plan = Instant::now();
        let ex =
            self.core.prepare(&target, &q_now, &xyz).map_err(|e| (e.class(), e.to_string()))?;
        let planning_ms = t_plan.elapsed().as_secs_f64() * 1e3;
        let duration = ex.trajectory.last().map_or(0.0, |p| p.t);
        let info = json!({
            "method": ex.path.method.name(), "waypoints": ex.path.waypoints.len(), "planning_ms": planning_ms,
            "path_planning_ms": ex.path.planning_time.as_secs_f64() * 1e3, "duration_s": duration, "obstacles": ex.obstacles,
            "rrt_iterations": ex.path.rrt.map(|(s, _)| s.iterations), "goal_q": ex.goal_q.to_vec(),
        });
        if ex.trajectory.len() > 1 {
            let arrived = if let Some(client) = self.out.follow.take() {
                let r = self.follow_trajectory(&client, node, &ex, duration, seq, &info, shutdown);
                self.out.follow = Some(client);
                // The controller's tolerance is ours; joint_states confirm it.
                r.and_then(|()| self.wait_arrival(&ex, 0.0, shared, shutdown))
            } else if let Some(publisher) = &self.out.trajectory {
                publisher
                    .publish(trajectory_msg(&ex))
                    .map_err(|e| fail("publish", format!("trajectory publish failed: {e}")))?;
                self.status("executing", seq, info.clone());
                self.last_motion_end = Some(Instant::now());
                self.wait_arrival(&ex, duration, shared, shutdown)
            } else {
                Err(fail("setup", "no way to the controller".into()))
            };
            self.last_motion_end = Some(Instant::now());
            arrived?;
        }
        let command = if a.gripper_open {
            self.params.gripper_open_position
        } else {
            self.params.gripper_closed_position
        };
        self.out
            .gripper
            .publish(Float64 { data: command })
            .map_err(|e| fail("publish", format!("gripper publish failed: {e}")))?;
        let changes = finger.is_none_or(|f| {
            (f - command).abs()
                > 0.05
                    * (self.params.gripper_closed_position - self.params.gripper_open_position)
                        .abs()
        });
        if changes && self.params.gripper_time_s > 0.0 {
            self.status(
                "gripper",
                seq,
                json!({ "reason": if a.gripper_open { "opening" } else { "closing" } }),
            );
            self.wait_gripper(command, shared, shutdown);
            self.last_motion_end = Some(Instant::now());
        }
        // Tracking error of the arm at the end, against the commanded TCP.
        let q_end = shared.with(|i| i.joints.map(|j| j.0)).unwrap_or(ex.goal_q);
        let reached = self.core.kinematics.tcp_in_base_link(&q_end);
        let want = crate::core::pose::isometry(target.position, target.orientation_xyzw)
            .unwrap_or(reached);
        let (dt, dr) = crate::core::kinematics::ik::pose_error(&reached, &want);
        let mut done = info;
        if let Some(o) = done.as_object_mut() {
            o.insert("tcp_error_mm".into(), json!(dt * 1e3));
            o.insert("tcp_error_deg".into(), json!(dr.to_degrees()));
            o.insert("gripper_command".into(), json!(command));
        }
        Ok(done)
    }

    /// The newest cloud that is fresh and was received at least `cloud_settle_s` after the
    /// last motion ended, waiting up to `staleness.cloud_s` for one.
    fn settled_cloud(&self, shared: &Shared, shutdown: &AtomicBool) -> Option<Arc<PointCloud2>> {
        let timeout = StdDuration::from_secs_f64(self.params.cloud_timeout_s);
        let not_before = self
            .last_motion_end
            .map(|t| t + StdDuration::from_secs_f64(self.params.cloud_settle_s));
        let give_up = Instant::now() + timeout;
        loop {
            let c = shared.with(|i| i.cloud.clone());
            if let Some((msg, at)) = c {
                if at.elapsed() <= timeout && not_before.is_none_or(|nb| at >= nb) {
                    return Some(msg);
                }
            }
            if Instant::now() > give_up || shutdown.load(Ordering::SeqCst) {
                return None;
            }
            std::thread::sleep(StdDuration::from_millis(10));
        }
    }

    /// Waits until the gripper joint reaches `command`, or stops moving for `GRIPPER_STALL`
    /// (closed on an object), or without gripper feedback for `execution.gripper_time_s`
    /// (also the upper bound).
    fn wait_gripper(&self, command: f64, shared: &Shared, shutdown: &AtomicBool) {
        const GRIPPER_STALL: StdDuration = StdDuration::from_millis(300);
        let start = Instant::now();
        let end = start + StdDuration::from_secs_f64(self.params.gripper_time_s);
        let range = (self.params.gripper_closed_position - self.params.gripper_open_position).abs();
        let mut last: Option<(f64, Instant)> = None;
        while Instant::now() < end && !shutdown.load(Ordering::SeqCst) {
            std::thread::sleep(StdDuration::from_millis(20));
            let Some(f) = shared.with(|i| i.joints.filter(|j| j.2 > start).and_then(|j| j.1))
            else {
                continue;
            };
            if (f - command).abs() <= 0.02 * range {
                return;
            }
            match last {
                Some((p, since)) if (f - p).abs() <= 1e-3 * range => {
                    if since.elapsed() >= GRIPPER_STALL && start.elapsed() >= GRIPPER_STALL {
                        return;
                    }
                }
                _ => last = Some((f, Instant::now())),
            }
        }
    }

    /// Sends the trajectory as a FollowJointTrajectory goal and waits for its result: the
    /// server must be found and answer the goal within `execution.action_timeout_s`, and the
    /// result come within the trajectory's duration + `arrival_timeout_s` (the goal's
    /// goal_time_tolerance) + that timeout again. Anything but SUCCEEDED with
    /// error_code SUCCESSFUL is a failure with check `controller` (or `arrival` when no result
    /// came); on shutdown the goal is cancelled.
    #[allow(clippy::too_many_arguments)]
    fn follow_trajectory(
        &mut self,
        client: &FollowJointTrajectoryClient,
        node: &Node,
        ex: &Execution,
        duration: f64,
        seq: u64,
        info: &serde_json::Value,
        shutdown: &AtomicBool,
    ) -> Result<(), Failure> {
        let fail = |class: &str, reason: String| -> Failure { (class.to_string(), reason) };
        let name = &self.params.topic_follow_joint_trajectory;
        let answer = StdDuration::from_secs_f64(self.params.action_timeout_s);
        let found = smol::block_on(smol::future::or(
            async {
                client.goal_client().wait_for_service(node).await;
                client.result_client().wait_for_service(node).await;
                true
            },
            async {
                smol::Timer::after(answer).await;
                false
            },
        ));
        if !found {
            return Err(fail(
                "controller",
                format!(
                    "no FollowJointTrajectory server at {name} within {:.1} s",
                    answer.as_secs_f64()
                ),
            ));
        }
        let goal = FollowJointTrajectoryGoal {
            trajectory: trajectory_msg(ex),
            goal_tolerance: UR_JOINT_NAMES
                .iter()
                .map(|n| JointTolerance {
                    name: n.to_string(),
                    position: self.params.goal_tolerance_rad,
                    ..Default::default()
                })
                .collect(),
            goal_time_tolerance: duration_from_secs(self.params.arrival_timeout_s),
            ..Default::default()
        };
        // The goal id is known before the answer: a goal answered too late is cancelled rather
        // than left to move the arm after the bridge reported a failure.
        let (request, goal_id) = client
            .send_goal(goal)
            .map_err(|e| fail("controller", format!("sending the goal to {name} failed: {e:?}")))?;
        let answer_by = Instant::now() + answer;
        let response = loop {
            match client.receive_goal_response(request) {
                Ok(Some(r)) => break r,
                Ok(None) if Instant::now() < answer_by && !shutdown.load(Ordering::SeqCst) => {
                    std::thread::sleep(StdDuration::from_millis(5))
                }
                Ok(None) => {
                    let _ = client.cancel_goal(goal_id);
                    return Err(fail(
                        "controller",
                        format!(
                            "{name} did not answer the goal within {:.1} s (goal cancelled)",
                            answer.as_secs_f64()
                        ),
                    ));
                }
                Err(e) => {
                    let _ = client.cancel_goal(goal_id);
                    return Err(fail(
                        "controller",
                        format!("reading {name}'s answer failed: {e:?}"),
                    ));
                }
            }
        };
        if !response.accepted {
            return Err(fail("controller", format!("{name} rejected the goal")));
        }
        self.status("executing", seq, info.clone());
        self.last_motion_end = Some(Instant::now());
        let budget = StdDuration::from_secs_f64(duration + self.params.arrival_timeout_s) + answer;
        let deadline = Instant::now() + budget;
        let mut outcome = None;
        // Poll in short slices so that a shutdown cancels the goal.
        let fut = client.async_request_result(goal_id);
        let mut fut = std::pin::pin!(fut);
        while outcome.is_none() && Instant::now() < deadline && !shutdown.load(Ordering::SeqCst) {
            outcome = smol::block_on(smol::future::or(async { Some(fut.as_mut().await) }, async {
                smol::Timer::after(StdDuration::from_millis(100)).await;
                None
            }));
        }
        match outcome {
            None if shutdown.load(Ordering::SeqCst) => {
                let _ = client.cancel_goal(goal_id);
                Err(fail("shutdown", "shut down while executing (goal cancelled)".into()))
            }
            None => {
                let _ = client.cancel_goal(goal_id);
                Err(fail("arrival", format!("no result from {name} {:.1} s after the goal was accepted (goal cancelled)", budget.as_secs_f64())))
            }
            Some(Err(e)) => {
                Err(fail("controller", format!("result request to {name} failed: {e:?}")))
            }
            Some(Ok((GoalStatusEnum::Succeeded, r))) if r.error_code == 0 => Ok(()),
            Some(Ok((status, r))) => Err(fail(
                "controller",
                format!(
                    "{name}: goal {status:?}, error_code {} {}: {}",
                    r.error_code,
                    r.code_name(),
                    r.error_string
                ),
            )),
        }
    }

    fn wait_arrival(
        &self,
        ex: &Execution,
        duration: f64,
        shared: &Shared,
        shutdown: &AtomicBool,
    ) -> Result<(), Failure> {
        let start = Instant::now();
        let deadline = start + StdDuration::from_secs_f64(duration + self.params.arrival_timeout_s);
        let tol = self.params.goal_tolerance_rad;
        loop {
            if shutdown.load(Ordering::SeqCst) {
                return Err(("shutdown".into(), "shut down while executing".into()));
            }
            let latest = shared.with(|i| i.joints.filter(|j| j.2 > start).map(|j| j.0));
            if let Some(q) = latest {
                let err = (0..6).map(|k| (q[k] - ex.goal_q[k]).abs()).fold(0.0, f64::max);
                if err <= tol {
                    return Ok(());
                }
                if Instant::now() > deadline {
                    return Err(("arrival".into(), format!("not at the goal {:.1} s after the trajectory's {duration:.1} s: largest joint error {err:.4} rad", self.params.arrival_timeout_s)));
                }
            } else if Instant::now() > deadline {
                return Err(("arrival".into(), "no joint states while executing".into()));
            }
            std::thread::sleep(StdDuration::from_millis(10));
        }
    }
}

/// The trajectory as trajectory_msgs/JointTrajectory (joints by name; stamp 0 = start now).
fn trajectory_msg(ex: &Execution) -> JointTrajectory {
    JointTrajectory {
        header: Header::default(),
        joint_names: UR_JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
        points: ex
            .trajectory
            .iter()
            .skip(1) // the first point is where the arm is now, at t = 0
            .map(|p| JointTrajectoryPoint {
                positions: p.q.to_vec(),
                velocities: p.qd.to_vec(),
                accelerations: vec![],
                effort: vec![],
                time_from_start: duration_from_secs(p.t),
            })
            .collect(),
    }
}
