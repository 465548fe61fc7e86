//! diagnostic_msgs: what node and bridge publish on `/diagnostics` for rqt_robot_monitor,
//! diagnostic_aggregator and Foxglove's diagnostics panel. Fields in the order of the .msg
//! definitions (CDR is positional).

use serde::{Deserialize, Serialize};

use super::{ros_type, Header, RosType};

/// diagnostic_msgs/KeyValue
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct KeyValue {
    pub key: String,
    pub value: String,
}

/// diagnostic_msgs/DiagnosticStatus. `level` is a byte: OK 0, WARN 1, ERROR 2, STALE 3.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    pub level: u8,
    /// `<node name>: <part>`, as diagnostic_updater names its tasks.
    pub name: String,
    pub message: String,
    pub hardware_id: String,
    pub values: Vec<KeyValue>,
}

/// diagnostic_msgs/DiagnosticArray
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DiagnosticArray {
    pub header: Header,
    pub status: Vec<DiagnosticStatus>,
}

ros_type!(
    KeyValue => "diagnostic_msgs/msg/KeyValue",
    DiagnosticStatus => "diagnostic_msgs/msg/DiagnosticStatus",
    DiagnosticArray => "diagnostic_msgs/msg/DiagnosticArray",
);
