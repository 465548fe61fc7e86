//! `pdfactor bridge`: DDS wiring around the clock-free [`ExecutionCore`].
//!
//! The DDS thread runs the spinner and the subscriptions, which stamp each action, joint state,
//! cloud and stop signal with its receipt time (seconds on the bridge's clock: monotonic, or `/clock` with `use_sim_time`) into an
//! inbox; the main thread feeds the inbox to the core, answers `~/pause` and `~/resume`
//! (std_srvs/Trigger) and calls the core's `tick` in a loop, and the core sends through one of
//! the two [`TrajectorySink`]s here: [`TopicSink`] (trajectory_msgs/JointTrajectory on
//! `topics.trajectory`) or [`ActionSink`] (control_msgs/FollowJointTrajectory goals), both with
//! the gripper command and the JSON status (std_msgs/String) publishers.
//!
//! A panic on any thread (see [`super::fatal`]) stops the arm, publishes a failed status with
//! check `panic` and ends the bridge with an error; so do SIGINT/SIGTERM, with `shutdown`.

use std::future::Future;
use std::panic::AssertUnwindSafe;
use std::pin::Pin;
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration as StdDuration, Instant};

use super::clock::RosClock;
use super::transforms::{clock_subscription, TfSubscriptions};
use crate::msgs::tf::{Clock, TfMessage};

use ros2_client::action::{ActionClient, ActionClientQosPolicies, GoalId, GoalStatusEnum};
use ros2_client::qos::{Durability, History, Reliability, WhenFull};
use ros2_client::service::CallServiceError;
use ros2_client::{
    ActionTypeName, Node, NodeOptions, Publisher, QosProfile, RmwRequestId, ServiceMapping,
};
use thiserror::Error;
use tracing::{info, warn};

use super::dds::{
    context_from_env, create_topic, for_each_message, latched_qos, new_node, reliable_qos,
    sensor_qos, spawn_dds_thread, topic_name, DdsError, PauseRequest, PauseServices,
};
use super::diagnostics::Diagnostics;
use crate::core::kinematics::arm::ArmModel;
use crate::core::kinematics::ur::UR_JOINT_NAMES;
use crate::core::planning::scene::RobotShapes;
use crate::core::planning::timing::MotionLimits;
use crate::logic::bridge::execution::{
    hold_trajectory, ControllerEvent, Dispatch, ExecutionCore, Next, SendError, StopReport,
    TrajectoryCommand, TrajectorySink,
};
use crate::logic::bridge::params::BridgeParams;
use crate::logic::bridge::status::{BridgeStatus, ControllerError};
use crate::logic::bridge::BridgeCore;
use crate::logic::diagnostics::bridge::{BridgeDiagnostics, BridgeInput};
use crate::msgs::control::{
    duration_from_secs, Float64, FollowJointTrajectoryFeedback, FollowJointTrajectoryGoal,
    FollowJointTrajectoryResult, JointTolerance, JointTrajectory,
};
use crate::msgs::operator::Bool;
use crate::msgs::{JointState, KeyframeAction, PointCloud2, StringMsg};

/// The loop's longest wait for an input before it ticks again (s).
const POLL_S: f64 = 0.01;
/// How long one poll of a pending action-client call may block the loop.
const ACTION_POLL_SLICE: StdDuration = StdDuration::from_millis(2);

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
    #[error("stopped after a panic: {0}")]
    Panicked(String),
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

/// What the subscriptions received since the loop last looked, with receipt times (s since
/// the bridge's start).
#[derive(Default)]
struct Inbox {
    actions: Vec<(KeyframeAction, f64)>,
    joints: Option<(JointState, f64)>,
    cloud: Option<(Arc<PointCloud2>, f64)>,
    stop_signals: Vec<(bool, f64)>,
    /// `/tf` (false) and `/tf_static` (true) messages.
    transforms: Vec<(TfMessage, bool)>,
}

impl Inbox {
    fn is_empty(&self) -> bool {
        self.actions.is_empty()
            && self.joints.is_none()
            && self.cloud.is_none()
            && self.stop_signals.is_empty()
            && self.transforms.is_empty()
    }
}

struct Shared {
    inbox: Mutex<Inbox>,
    wake: Condvar,
}

impl Shared {
    fn put(&self, f: impl FnOnce(&mut Inbox)) {
        f(&mut self.inbox.lock().unwrap_or_else(|e| e.into_inner()));
        self.wake.notify_one();
    }

    /// Everything received so far; waits up to `timeout` for something when there is nothing.
    fn take(&self, timeout: StdDuration) -> Inbox {
        let mut g = self.inbox.lock().unwrap_or_else(|e| e.into_inner());
        if g.is_empty() && !timeout.is_zero() {
            g = self.wake.wait_timeout(g, timeout).unwrap_or_else(|e| e.into_inner()).0;
        }
        std::mem::take(&mut *g)
    }
}

/// Runs the bridge until `shutdown` becomes true.
pub fn run_bridge(params: BridgeParams, shutdown: Arc<AtomicBool>) -> Result<(), BridgeNodeError> {
    super::fatal::install_panic_hook();
    let core = build_core(&params)?;
    let (context, domain_id) = context_from_env()?;
    let mut node = new_node(&context, "pdfactor_bridge", NodeOptions::new().enable_rosout(true))?;
    let t_action = create_topic::<KeyframeAction>(&node, &params.topic_action, &reliable_qos(10))?;
    let t_joints = create_topic::<JointState>(&node, &params.topic_joint_states, &sensor_qos())?;
    let t_points = create_topic::<PointCloud2>(&node, &params.topic_points, &sensor_qos())?;
    let t_grip = create_topic::<Float64>(&node, &params.topic_gripper_command, &reliable_qos(10))?;
    let t_status = create_topic::<StringMsg>(&node, &params.topic_status, &reliable_qos(10))?;
    let t_stop = create_topic::<Bool>(&node, &params.topic_stop, &latched_qos())?;
    let sub_stop = node
        .create_subscription::<Bool>(&t_stop, Some(latched_qos()))
        .map_err(|e| DdsError::create("stop", e))?;
    let services = PauseServices::new(&mut node, "/pdfactor_bridge")?;
    let clock = Arc::new(RosClock::new(params.use_sim_time));
    let node_name = node.fully_qualified_name().trim_start_matches('/').to_string();
    let diagnostics = Diagnostics::new(BridgeDiagnostics::new(&node_name, &params), clock.clone());
    let pub_diagnostics = super::diagnostics::publisher(&mut node)?;
    let inject = super::fatal::InjectedPanic::from_env(&mut node)?;
    let tf_subscriptions = TfSubscriptions::new(&mut node)?;
    let sub_clock = if params.use_sim_time { Some(clock_subscription(&mut node)?) } else { None };
    let sub_action = node
        .create_subscription::<KeyframeAction>(&t_action, Some(reliable_qos(10)))
        .map_err(|e| DdsError::create("action", e))?;
    let sub_joints = node
        .create_subscription::<JointState>(&t_joints, Some(sensor_qos()))
        .map_err(|e| DdsError::create("joint_states", e))?;
    let sub_points = node
        .create_subscription::<PointCloud2>(&t_points, Some(sensor_qos()))
        .map_err(|e| DdsError::create("points", e))?;
    let outputs = Outputs {
        gripper: node
            .create_publisher(&t_grip, Some(reliable_qos(10)))
            .map_err(|e| DdsError::create("gripper", e))?,
        status: node
            .create_publisher(&t_status, Some(reliable_qos(10)))
            .map_err(|e| DdsError::create("status", e))?,
        diagnostics: diagnostics.clone(),
    };
    // One way to the controller: the topic, or the action (then nothing on the topic).
    let way = if params.interface == "action" {
        Way::Action(follow_joint_trajectory_client(
            &mut node,
            &params.topic_follow_joint_trajectory,
        )?)
    } else {
        let t_traj =
            create_topic::<JointTrajectory>(&node, &params.topic_trajectory, &reliable_qos(10))?;
        Way::Topic(
            node.create_publisher(&t_traj, Some(reliable_qos(10)))
                .map_err(|e| DdsError::create("trajectory", e))?,
        )
    };
    let shared = Arc::new(Shared { inbox: Mutex::new(Inbox::default()), wake: Condvar::new() });
    let spinner = node.spinner().map_err(|e| DdsError::create("spinner", e))?;
    let rx = shared.clone();
    let rx_clock = clock.clone();
    let (loop_diagnostics, diagnostics_rate_hz) = (diagnostics.clone(), params.diagnostics_rate_hz);
    spawn_dds_thread("bridge-dds", spinner, move || {
        let (s, c) = (rx.clone(), rx_clock.clone());
        let actions = for_each_message("action", sub_action, move |msg: KeyframeAction| {
            let at_s = c.now_s();
            s.put(|i| i.actions.push((msg, at_s)))
        });
        let (s, c, d) = (rx.clone(), rx_clock.clone(), diagnostics.clone());
        let joints = for_each_message("joint_states", sub_joints, move |msg: JointState| {
            let at_s = c.now_s();
            d.with(|d| d.on_input(BridgeInput::JointStates, at_s));
            s.put(|i| i.joints = Some((msg, at_s)))
        });
        let (s, c, d) = (rx.clone(), rx_clock.clone(), diagnostics.clone());
        let points = for_each_message("points", sub_points, move |msg: PointCloud2| {
            let at_s = c.now_s();
            d.with(|d| d.on_input(BridgeInput::Points, at_s));
            s.put(|i| i.cloud = Some((Arc::new(msg), at_s)))
        });
        let (s, c) = (rx.clone(), rx_clock.clone());
        let stop = for_each_message("stop", sub_stop, move |msg: Bool| {
            let at_s = c.now_s();
            s.put(|i| i.stop_signals.push((msg.data, at_s)))
        });
        let mut tasks = vec![actions, joints, points, stop];
        let s = rx.clone();
        tasks.extend(
            tf_subscriptions
                .tasks(move |msg, is_static| s.put(|i| i.transforms.push((msg, is_static)))),
        );
        if let Some(sub) = sub_clock {
            let c = rx_clock.clone();
            tasks.push(for_each_message("clock", sub, move |msg: Clock| c.on_clock(&msg)));
        }
        tasks.extend(inject.map(super::fatal::InjectedPanic::task));
        tasks.extend(super::diagnostics::task(
            pub_diagnostics,
            diagnostics_rate_hz,
            diagnostics,
            BridgeDiagnostics::report,
        ));
        tasks
    })?;
    let node = Rc::new(node);
    let (mut sink, to): (Box<dyn TrajectorySink>, String) = match way {
        Way::Action(client) => {
            let sink = ActionSink::new(
                outputs,
                client,
                node.clone(),
                &params.topic_follow_joint_trajectory,
                params.action_timeout_s,
                clock.clone(),
            );
            (Box::new(sink), format!("action {}", params.topic_follow_joint_trajectory))
        }
        Way::Topic(trajectory) => (
            Box::new(TopicSink { outputs, trajectory, clock: clock.clone() }),
            params.topic_trajectory.clone(),
        ),
    };
    info!(domain_id, urdf = %params.robot_urdf, "pdfactor bridge up: {} -> {to}", params.topic_action);
    let stop_time_s = params.stop_time_s;
    let mut exec = ExecutionCore::new(params, core);
    let now_s = || clock.now_s();
    let mut wait = StdDuration::ZERO;
    while !shutdown.load(Ordering::SeqCst) {
        let step = std::panic::catch_unwind(AssertUnwindSafe(|| {
            let inbox = shared.take(wait);
            for (msg, is_static) in &inbox.transforms {
                exec.on_tf(msg, *is_static);
            }
            for (stop, at_s) in inbox.stop_signals {
                exec.on_stop_signal(stop, at_s);
            }
            let at_s = now_s();
            services.serve(|request| match request {
                PauseRequest::Pause => {
                    exec.pause("~/pause", at_s);
                    Ok(())
                }
                PauseRequest::Resume => exec.resume(),
            });
            for (action, at_s) in inbox.actions {
                exec.on_action(action, at_s);
            }
            if let Some((msg, at_s)) = inbox.joints {
                exec.on_joint_state(&msg, at_s);
            }
            if let Some((msg, at_s)) = inbox.cloud {
                exec.on_cloud(msg, at_s);
            }
            let next = exec.tick(now_s(), sink.as_mut());
            loop_diagnostics.with(|d| d.on_state(exec.state()));
            next
        }));
        let panicked = match step {
            Ok(next) => {
                wait = match next {
                    Next::Now => StdDuration::ZERO,
                    Next::Wait => StdDuration::from_secs_f64(POLL_S),
                };
                super::fatal::panic_message()
            }
            Err(_) => Some(super::fatal::panic_message().unwrap_or_else(|| "bridge loop".into())),
        };
        if let Some(message) = panicked {
            let moving = exec.moving();
            exec.panicked(&message, now_s(), sink.as_mut());
            if !moving {
                // The core may have lost the run in the unwinding: hold wherever the arm is.
                if let Some(q) = exec.last_joints() {
                    sink.stop(&hold_trajectory(&q, &[0.0; 6], stop_time_s), now_s());
                }
            }
            // The DDS thread may be gone, and dropping its entities waits on it (seconds):
            // leave them to the process exit, which follows once the stop and the status are
            // out.
            std::thread::sleep(super::fatal::LINGER);
            std::mem::forget(sink);
            std::mem::forget(node);
            return Err(BridgeNodeError::Panicked(message));
        }
    }
    info!("shutting down");
    exec.shutdown(now_s(), sink.as_mut());
    // The hold trajectory (a moving arm's stop) and the final status are reliable samples: the
    // DDS thread needs a moment to resend one that was lost before the writers go away.
    std::thread::sleep(super::fatal::LINGER);
    drop(sink);
    drop(node);
    Ok(())
}

/// `execution.interface`: how trajectories reach the controller. Built once at start and
/// consumed at once, so the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
enum Way {
    Action(FollowJointTrajectoryClient),
    Topic(Publisher<JointTrajectory>),
}

type FollowJointTrajectoryClient = ActionClient<
    FollowJointTrajectoryGoal,
    FollowJointTrajectoryResult,
    FollowJointTrajectoryFeedback,
>;

fn follow_joint_trajectory_client(
    node: &mut Node,
    name: &str,
) -> Result<FollowJointTrajectoryClient, DdsError> {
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
    node.create_action_client::<FollowJointTrajectoryGoal, FollowJointTrajectoryResult, FollowJointTrajectoryFeedback>(
        ServiceMapping::Enhanced,
        &topic_name(name)?,
        &ActionTypeName::new("control_msgs", "FollowJointTrajectory"),
        policies,
    )
    .map_err(|e| DdsError::create("follow_joint_trajectory action client", e))
}

/// The publishers both sinks have.
struct Outputs {
    gripper: Publisher<Float64>,
    status: Publisher<StringMsg>,
    diagnostics: Diagnostics<BridgeDiagnostics>,
}

impl Outputs {
    fn gripper(&self, command: f64) -> Result<(), SendError> {
        self.gripper.publish(Float64 { data: command }).map_err(SendError::new)
    }

    fn status(&self, status: &BridgeStatus) {
        let at_s = self.diagnostics.now_s();
        self.diagnostics.with(|d| d.on_status(status, at_s));
        // A lost status is logged and not retried: the next one says where the bridge is.
        if let Err(e) = self.status.publish(StringMsg { data: status.to_json() }) {
            warn!("status publish failed: {e}");
        }
    }
}

/// `execution.interface: topic`: the trajectory on `topics.trajectory`; arrival is judged
/// from joint states only.
struct TopicSink {
    outputs: Outputs,
    trajectory: Publisher<JointTrajectory>,
    clock: Arc<RosClock>,
}

impl TrajectorySink for TopicSink {
    fn send_trajectory(&mut self, command: &TrajectoryCommand) -> Result<Dispatch, SendError> {
        self.trajectory.publish(command.trajectory.clone()).map_err(SendError::new)?;
        Ok(Dispatch::Started)
    }

    fn stop(&mut self, hold: &JointTrajectory, cause_s: f64) -> StopReport {
        // A lost stop is retried by nothing here: the failed status says it was attempted, and
        // the operator's stop topic and the controller's own limits remain.
        if let Err(e) = self.trajectory.publish(hold.clone()) {
            warn!("stop (hold trajectory) publish failed: {e}");
        }
        let latency_s = self.clock.now_s() - cause_s;
        StopReport { stopped_by: "hold_trajectory", latency_s }
    }

    fn send_gripper(&mut self, command: f64) -> Result<(), SendError> {
        self.outputs.gripper(command)
    }

    fn status(&mut self, status: &BridgeStatus) {
        self.outputs.status(status)
    }

    fn poll_controller(&mut self) -> Option<ControllerEvent> {
        None
    }
}

type ResultFuture = Pin<
    Box<
        dyn Future<
            Output = Result<(GoalStatusEnum, FollowJointTrajectoryResult), CallServiceError<()>>,
        >,
    >,
>;

/// Where the goal in progress is.
enum Goal {
    None,
    /// Waiting for the goal and result services (from `since`, at most the action timeout).
    AwaitingServer {
        since: Instant,
        found: Pin<Box<dyn Future<Output = ()>>>,
        goal: Box<FollowJointTrajectoryGoal>,
    },
    /// Sent; waiting for the server's answer (from `since`, at most the action timeout).
    Answering {
        since: Instant,
        request: RmwRequestId,
        goal_id: GoalId,
    },
    /// Accepted; waiting for the result (its deadline is the core's).
    Running {
        goal_id: GoalId,
        result: ResultFuture,
    },
}

/// `execution.interface: action`: the trajectory as a FollowJointTrajectory goal. The server
/// must be found and answer the goal within `execution.action_timeout_s` each (else a
/// `controller` failure; a goal answered too late is cancelled rather than left to move the
/// arm after the bridge reported a failure); the result is polled without blocking the loop
/// for more than [`ACTION_POLL_SLICE`]. Anything but SUCCEEDED with error_code SUCCESSFUL is a
/// `controller` failure.
struct ActionSink {
    outputs: Outputs,
    client: Rc<FollowJointTrajectoryClient>,
    node: Rc<Node>,
    name: String,
    timeout: StdDuration,
    goal: Goal,
    clock: Arc<RosClock>,
}

/// Polls `f` for at most [`ACTION_POLL_SLICE`].
fn poll_slice<T>(f: Pin<&mut (dyn Future<Output = T> + '_)>) -> Option<T> {
    smol::block_on(smol::future::or(async { Some(f.await) }, async {
        smol::Timer::after(ACTION_POLL_SLICE).await;
        None
    }))
}

impl ActionSink {
    fn new(
        outputs: Outputs,
        client: FollowJointTrajectoryClient,
        node: Rc<Node>,
        name: &str,
        timeout_s: f64,
        clock: Arc<RosClock>,
    ) -> Self {
        Self {
            outputs,
            client: Rc::new(client),
            node,
            name: name.to_string(),
            timeout: StdDuration::from_secs_f64(timeout_s),
            goal: Goal::None,
            clock,
        }
    }

    /// Cancels the goal in progress; true when there was one.
    fn cancel(&mut self) -> bool {
        match std::mem::replace(&mut self.goal, Goal::None) {
            Goal::Answering { goal_id, .. } | Goal::Running { goal_id, .. } => {
                self.cancel_goal(goal_id);
                true
            }
            Goal::AwaitingServer { .. } | Goal::None => false,
        }
    }

    fn cancel_goal(&self, goal_id: GoalId) {
        // The cancel's answer is not awaited: the action has failed (or the bridge stops)
        // either way; a cancel that cannot even be sent is logged.
        if let Err(e) = self.client.cancel_goal(goal_id) {
            warn!("cancelling the goal at {} failed: {e}", self.name);
        }
    }

    fn failed(&self, e: ControllerError) -> Option<ControllerEvent> {
        Some(ControllerEvent::Failed(e))
    }
}

impl TrajectorySink for ActionSink {
    fn send_trajectory(&mut self, command: &TrajectoryCommand) -> Result<Dispatch, SendError> {
        let goal = FollowJointTrajectoryGoal {
            trajectory: command.trajectory.clone(),
            goal_tolerance: UR_JOINT_NAMES
                .iter()
                .map(|n| JointTolerance {
                    name: n.to_string(),
                    position: command.goal_tolerance_rad,
                    ..Default::default()
                })
                .collect(),
            goal_time_tolerance: duration_from_secs(command.goal_time_tolerance_s),
            ..Default::default()
        };
        let (client, node) = (self.client.clone(), self.node.clone());
        let found = Box::pin(async move {
            client.goal_client().wait_for_service(&node).await;
            client.result_client().wait_for_service(&node).await;
        });
        if self.cancel() {
            warn!("a new goal replaced the one in progress at {}", self.name);
        }
        self.goal = Goal::AwaitingServer { since: Instant::now(), found, goal: Box::new(goal) };
        Ok(Dispatch::AwaitingAcceptance)
    }

    fn stop(&mut self, _hold: &JointTrajectory, cause_s: f64) -> StopReport {
        // The controller holds the arm when its goal is cancelled; a goal not yet sent is
        // dropped.
        self.cancel();
        let latency_s = self.clock.now_s() - cause_s;
        StopReport { stopped_by: "goal_cancel", latency_s }
    }

    fn send_gripper(&mut self, command: f64) -> Result<(), SendError> {
        self.outputs.gripper(command)
    }

    fn status(&mut self, status: &BridgeStatus) {
        self.outputs.status(status)
    }

    fn poll_controller(&mut self) -> Option<ControllerEvent> {
        let name = self.name.clone();
        match std::mem::replace(&mut self.goal, Goal::None) {
            Goal::None => None,
            Goal::AwaitingServer { since, mut found, goal } => {
                if poll_slice(found.as_mut()).is_none() {
                    if since.elapsed() >= self.timeout {
                        return self.failed(ControllerError::NoServer {
                            name,
                            timeout_s: self.timeout.as_secs_f64(),
                        });
                    }
                    self.goal = Goal::AwaitingServer { since, found, goal };
                    return None;
                }
                // The goal id is known before the answer, so that a late answer can be cancelled.
                match self.client.send_goal(*goal) {
                    Ok((request, goal_id)) => {
                        self.goal = Goal::Answering { since: Instant::now(), request, goal_id };
                        None
                    }
                    Err(e) => {
                        self.failed(ControllerError::SendGoal { name, reason: e.to_string() })
                    }
                }
            }
            Goal::Answering { since, request, goal_id } => match self
                .client
                .receive_goal_response(request)
            {
                Ok(Some(r)) if r.accepted => {
                    let client = self.client.clone();
                    self.goal = Goal::Running {
                        goal_id,
                        result: Box::pin(async move { client.async_request_result(goal_id).await }),
                    };
                    Some(ControllerEvent::Accepted)
                }
                Ok(Some(_)) => self.failed(ControllerError::Rejected { name }),
                Ok(None) if since.elapsed() < self.timeout => {
                    self.goal = Goal::Answering { since, request, goal_id };
                    None
                }
                Ok(None) => {
                    self.cancel_goal(goal_id);
                    self.failed(ControllerError::NoAnswer {
                        name,
                        timeout_s: self.timeout.as_secs_f64(),
                    })
                }
                Err(e) => {
                    self.cancel_goal(goal_id);
                    self.failed(ControllerError::ReadAnswer { name, reason: e.to_string() })
                }
            },
            Goal::Running { goal_id, mut result } => match poll_slice(result.as_mut()) {
                None => {
                    self.goal = Goal::Running { goal_id, result };
                    None
                }
                Some(Ok((GoalStatusEnum::Succeeded, r))) if r.error_code == 0 => {
                    Some(ControllerEvent::Succeeded)
                }
                Some(Ok((status, r))) => self.failed(ControllerError::GoalFailed {
                    name,
                    status: format!("{status:?}"),
                    error_code: r.error_code,
                    code_name: r.code_name(),
                    error_string: r.error_string,
                }),
                Some(Err(e)) => {
                    self.failed(ControllerError::ResultRequest { name, reason: e.to_string() })
                }
            },
        }
    }
}
