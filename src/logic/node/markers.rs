//! RViz markers for a proposal: the target gripper drawn as lines, and every candidate as a
//! sphere coloured by the density of its mode.

use nalgebra::{Point3, Vector3};

use crate::core::policy::ActionProposal;
use crate::core::pose;

use crate::msgs::convert::pose_msg;
use crate::msgs::{
    marker, ColorRGBA, Duration, Header, Marker, MarkerArray, Point, Pose, Vector3 as V3,
};

const NS: &str = "pdfactor";

/// Gripper outline in the TCP frame (z = approach): palm bar, two fingers, stem to the flange.
fn gripper_segments(open: bool) -> Vec<(Point3<f64>, Point3<f64>)> {
    let half = if open { 0.045 } else { 0.01 };
    let p = |x: f64, y: f64, z: f64| Point3::new(x, y, z);
    vec![
        (p(0.0, -half, -0.05), p(0.0, half, -0.05)),
        (p(0.0, -half, -0.05), p(0.0, -half, 0.0)),
        (p(0.0, half, -0.05), p(0.0, half, 0.0)),
        (p(0.0, 0.0, -0.05), p(0.0, 0.0, -0.12)),
    ]
}

pub fn proposal_markers(
    header: &Header,
    proposal: &ActionProposal,
    with_candidates: bool,
) -> MarkerArray {
    let c = &proposal.chosen;
    let mut markers = Vec::new();
    if let Some(tcp) = pose::isometry(c.position, c.orientation_xyzw) {
        let mut points = Vec::new();
        for (a, b) in gripper_segments(proposal.gripper_open) {
            for q in [tcp * a, tcp * b] {
                points.push(Point { x: q.x, y: q.y, z: q.z });
            }
        }
        let colour = if proposal.collision_avoidance {
            ColorRGBA { r: 1.0, g: 0.6, b: 0.0, a: 1.0 }
        } else {
            ColorRGBA { r: 0.1, g: 0.9, b: 0.2, a: 1.0 }
        };
        markers.push(Marker {
            header: header.clone(),
            ns: NS.into(),
            id: 0,
            type_: marker::LINE_LIST,
            action: marker::ADD,
            pose: Pose::default(),
            scale: V3 { x: 0.006, y: 0.0, z: 0.0 },
            color: colour,
            points,
            ..Marker::default()
        });
        // Approach axis, for a quick look at the orientation.
        let z = tcp.rotation * Vector3::z();
        let start = tcp.translation.vector - z * 0.12;
        markers.push(Marker {
            header: header.clone(),
            ns: NS.into(),
            id: 1,
            type_: marker::ARROW,
            action: marker::ADD,
            pose: Pose::default(),
            scale: V3 { x: 0.008, y: 0.016, z: 0.02 },
            color: ColorRGBA { r: 0.2, g: 0.4, b: 1.0, a: 0.8 },
            points: vec![
                Point { x: start.x, y: start.y, z: start.z },
                Point { x: c.position[0], y: c.position[1], z: c.position[2] },
            ],
            ..Marker::default()
        });
    }
    if with_candidates && !proposal.candidates.is_empty() {
        let (points, colors) = proposal
            .candidates
            .iter()
            .filter(|k| k.position.iter().all(|v| v.is_finite()))
            .map(|k| {
                let d = k.density.clamp(0.0, 1.0);
                (
                    Point { x: k.position[0], y: k.position[1], z: k.position[2] },
                    ColorRGBA { r: d, g: 0.2, b: 1.0 - d, a: 0.9 },
                )
            })
            .unzip();
        markers.push(Marker {
            header: header.clone(),
            ns: NS.into(),
            id: 2,
            type_: marker::SPHERE_LIST,
            action: marker::ADD,
            pose: pose_msg([0.0; 3], [0.0, 0.0, 0.0, 1.0]),
            scale: V3 { x: 0.012, y: 0.012, z: 0.012 },
            color: ColorRGBA { r: 1.0, g: 1.0, b: 1.0, a: 1.0 },
            lifetime: Duration::default(),
            points,
            colors,
            ..Marker::default()
        });
    }
    MarkerArray { markers }
}
