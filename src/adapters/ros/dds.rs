//! What every DDS process of the project sets up the same way: the domain id from
//! `ROS_DOMAIN_ID`, the context, topic names, the QoS profiles, topics named by their message
//! struct, the std_srvs/Trigger servers, and the thread that runs the spinner and the
//! subscription streams.

use std::future::Future;
use std::pin::Pin;
use std::time::Duration;

use futures::StreamExt;
use ros2_client::dds::rustdds::Topic;
use ros2_client::names::NameError;
use ros2_client::qos::{Durability, History, Reliability, WhenFull};
use ros2_client::{
    Context, ContextOptions, Name, Node, NodeName, NodeOptions, QosProfile, Server, ServiceMapping,
    ServiceTypeName, Spinner, Subscription,
};
use serde::de::DeserializeOwned;
use thiserror::Error;
use tracing::warn;

use super::messages::type_name_of;
use crate::logic::halt::ResumeError;
use crate::msgs::operator::{TriggerRequest, TriggerResponse};
use crate::msgs::RosType;

/// Why a ROS process could not set itself up.
#[derive(Debug, Error)]
pub enum DdsError {
    #[error("ROS_DOMAIN_ID '{0}' is not an integer in 0..=232")]
    DomainId(String),
    #[error("bad topic name '{name}': {source}")]
    TopicName { name: String, source: NameError },
    #[error("bad node name '{name}': {source}")]
    NodeName { name: String, source: NameError },
    /// A ros2-client call failed; `what` names the entity being created.
    #[error("creating {what}: {reason}")]
    Create { what: String, reason: String },
    #[error("starting the DDS thread: {0}")]
    Thread(#[source] std::io::Error),
}

impl DdsError {
    /// A failed ros2-client call, with its error's Display text.
    pub fn create(what: impl Into<String>, e: impl std::fmt::Display) -> Self {
        DdsError::Create { what: what.into(), reason: e.to_string() }
    }
}

/// The domain id from `ROS_DOMAIN_ID` (0 when unset or empty). `Context::new()` ignores the
/// variable, so every process reads it here.
pub fn domain_id_from_env() -> Result<u16, DdsError> {
    match std::env::var("ROS_DOMAIN_ID") {
        Ok(s) if !s.trim().is_empty() => parse_domain_id(&s),
        _ => Ok(0),
    }
}

fn parse_domain_id(s: &str) -> Result<u16, DdsError> {
    s.trim()
        .parse::<u16>()
        .ok()
        .filter(|d| *d <= 232)
        .ok_or_else(|| DdsError::DomainId(s.to_string()))
}

/// A DDS context on the domain of `ROS_DOMAIN_ID`, and that domain id.
pub fn context_from_env() -> Result<(Context, u16), DdsError> {
    let domain_id = domain_id_from_env()?;
    let context = Context::with_options(ContextOptions::new().domain_id(domain_id))
        .map_err(|e| DdsError::create("the DDS context", e))?;
    Ok((context, domain_id))
}

/// The node `name` in the root namespace of `context`.
pub fn new_node(context: &Context, name: &str, options: NodeOptions) -> Result<Node, DdsError> {
    let node_name = NodeName::new("/", name)
        .map_err(|source| DdsError::NodeName { name: name.to_string(), source })?;
    context
        .new_node(node_name, options)
        .map_err(|e| DdsError::create(format!("the node {name}"), e))
}

pub fn topic_name(s: &str) -> Result<Name, DdsError> {
    Name::parse(s).map_err(|source| DdsError::TopicName { name: s.to_string(), source })
}

/// Sensor-data QoS: best effort, volatile, keep the newest one. Matches reliable publishers
/// too, and avoids RustDDS's stall on reliable fragmented samples.
pub fn sensor_qos() -> QosProfile {
    QosProfile::subscription_default()
        .reliability(Reliability::BestEffort)
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 1 })
}

/// Reliable, keep the newest `depth`; a full history blocks a write for at most 100 ms.
pub fn reliable_qos(depth: usize) -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::Reliable {
            when_full: WhenFull::Wait(Duration::from_millis(100)),
        })
        .history(History::KeepLast { depth })
}

/// Reliable, transient local, the newest one: a late subscriber gets the current value (the
/// stop topic).
pub fn latched_qos() -> QosProfile {
    reliable_qos(1).durability(Durability::TransientLocal)
}

type TriggerServer = Server<TriggerRequest, TriggerResponse>;

/// A node's `~/pause` and `~/resume` (std_srvs/Trigger), answered from its own loop.
pub struct PauseServices {
    pause: TriggerServer,
    resume: TriggerServer,
}

impl PauseServices {
    /// `<node_name>/pause` and `<node_name>/resume`.
    pub fn new(node: &mut Node, node_name: &str) -> Result<Self, DdsError> {
        Ok(Self {
            pause: trigger_server(node, node_name, "pause")?,
            resume: trigger_server(node, node_name, "resume")?,
        })
    }

    /// Answers the requests that came, each through `on` (a resume's error is the response's
    /// message).
    pub fn serve(&self, mut on: impl FnMut(PauseRequest) -> Result<(), ResumeError>) {
        for (server, request) in
            [(&self.pause, PauseRequest::Pause), (&self.resume, PauseRequest::Resume)]
        {
            while let Ok(Some((id, _))) = server.receive_request() {
                let response = match on(request) {
                    Ok(()) => TriggerResponse { success: true, message: request.done().into() },
                    Err(e) => TriggerResponse { success: false, message: e.to_string() },
                };
                if let Err(e) = server.send_response(id, response) {
                    warn!("trigger response failed: {e}");
                }
            }
        }
    }
}

/// A request to a node's [`PauseServices`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PauseRequest {
    Pause,
    Resume,
}

impl PauseRequest {
    /// The message of a successful response.
    fn done(self) -> &'static str {
        match self {
            PauseRequest::Pause => "paused",
            PauseRequest::Resume => "resumed",
        }
    }
}

/// The std_srvs/Trigger service `<node>/<name>` (the node's `~/<name>`).
fn trigger_server(node: &mut Node, node_name: &str, name: &str) -> Result<TriggerServer, DdsError> {
    let service = Name::new(node_name, name)
        .map_err(|source| DdsError::TopicName { name: format!("{node_name}/{name}"), source })?;
    let qos = reliable_qos(10).durability(Durability::Volatile);
    node.create_server::<TriggerRequest, TriggerResponse>(
        ServiceMapping::Enhanced,
        &service,
        &ServiceTypeName::new("std_srvs", "Trigger"),
        qos.clone(),
        qos,
    )
    .map_err(|e| DdsError::create(format!("service {node_name}/{name}"), e))
}

/// The topic `name` of message type `T` (its DDS type name from [`RosType::TYPE_NAME`]).
pub fn create_topic<T: RosType>(
    node: &Node,
    name: &str,
    qos: &QosProfile,
) -> Result<Topic, DdsError> {
    node.create_topic(&topic_name(name)?, type_name_of::<T>(), qos)
        .map_err(|e| DdsError::create(format!("topic {name}"), e))
}

/// A task of the DDS thread (a subscription stream loop).
pub type DdsTask = Pin<Box<dyn Future<Output = ()>>>;

/// The task that hands every message of `subscription` to `on_message`, logging read errors
/// with the topic's `name`.
pub fn for_each_message<M: DeserializeOwned + 'static>(
    name: &'static str,
    subscription: Subscription<M>,
    mut on_message: impl FnMut(M) + 'static,
) -> DdsTask {
    Box::pin(async move {
        let mut stream = std::pin::pin!(subscription.async_stream());
        while let Some(r) = stream.next().await {
            match r {
                Ok((msg, _)) => on_message(msg),
                Err(e) => warn!("{name}: {e}"),
            }
        }
    })
}

/// Starts the thread `name` that runs the node's spinner and the tasks `make_tasks` builds
/// (on that thread: subscription streams are not `Send`) on one local executor, until the
/// process ends. A spinner that stops is logged.
pub fn spawn_dds_thread(
    name: &str,
    spinner: Spinner,
    make_tasks: impl FnOnce() -> Vec<DdsTask> + Send + 'static,
) -> Result<(), DdsError> {
    std::thread::Builder::new()
        .name(name.into())
        .spawn(move || {
            let ex = smol::LocalExecutor::new();
            ex.spawn(async move {
                if let Err(e) = spinner.spin().await {
                    warn!("DDS spinner stopped: {e}");
                }
            })
            .detach();
            for task in make_tasks() {
                ex.spawn(task).detach();
            }
            smol::block_on(ex.run(futures::future::pending::<()>()));
        })
        .map(|_| ())
        .map_err(DdsError::Thread)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn domain_ids_outside_the_ros_range_are_refused_by_name() {
        assert_eq!(parse_domain_id(" 17 ").unwrap(), 17);
        assert_eq!(parse_domain_id("232").unwrap(), 232);
        for bad in ["233", "-1", "x", "1.5"] {
            let e = parse_domain_id(bad).unwrap_err();
            assert!(e.to_string().contains(&format!("'{bad}'")), "{e}");
        }
    }

    #[test]
    fn topic_names_are_checked() {
        assert!(topic_name("/pdfactor/action").is_ok());
        let e = topic_name("/bad name").unwrap_err();
        assert!(e.to_string().starts_with("bad topic name '/bad name'"), "{e}");
    }
}
