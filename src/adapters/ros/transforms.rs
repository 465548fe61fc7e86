//! `/tf` and `/tf_static` (tf2_msgs/TFMessage) and `/clock` subscriptions, with the QoS tf2_ros
//! and rclcpp use: reliable depth 100 for `/tf`, the same transient local for `/tf_static` (a
//! late joiner still gets every static broadcaster's transforms), best effort for `/clock`.

use ros2_client::{Node, Subscription};

use super::dds::{create_topic, for_each_message, reliable_qos, sensor_qos, DdsError, DdsTask};
use crate::msgs::tf::{Clock, TfMessage, TOPIC_TF, TOPIC_TF_STATIC};
use ros2_client::qos::Durability;

const TF_DEPTH: usize = 100;

pub struct TfSubscriptions {
    tf: Subscription<TfMessage>,
    tf_static: Subscription<TfMessage>,
}

impl TfSubscriptions {
    pub fn new(node: &mut Node) -> Result<Self, DdsError> {
        let dynamic_qos = reliable_qos(TF_DEPTH);
        let static_qos = reliable_qos(TF_DEPTH).durability(Durability::TransientLocal);
        let t_tf = create_topic::<TfMessage>(node, TOPIC_TF, &dynamic_qos)?;
        let t_static = create_topic::<TfMessage>(node, TOPIC_TF_STATIC, &static_qos)?;
        Ok(Self {
            tf: node
                .create_subscription(&t_tf, Some(dynamic_qos))
                .map_err(|e| DdsError::create("the /tf subscription", e))?,
            tf_static: node
                .create_subscription(&t_static, Some(static_qos))
                .map_err(|e| DdsError::create("the /tf_static subscription", e))?,
        })
    }

    /// The DDS thread's tasks: `on_transforms(message, is_static)` for each message.
    pub fn tasks(self, on_transforms: impl Fn(TfMessage, bool) + Clone + 'static) -> Vec<DdsTask> {
        let on_static = on_transforms.clone();
        vec![
            for_each_message("tf", self.tf, move |m: TfMessage| on_transforms(m, false)),
            for_each_message("tf_static", self.tf_static, move |m: TfMessage| on_static(m, true)),
        ]
    }
}

/// The `/clock` subscription when `use_sim_time` (best effort, the newest only).
pub fn clock_subscription(node: &mut Node) -> Result<Subscription<Clock>, DdsError> {
    let t_clock = create_topic::<Clock>(node, "/clock", &sensor_qos())?;
    node.create_subscription(&t_clock, Some(sensor_qos()))
        .map_err(|e| DdsError::create("the /clock subscription", e))
}
