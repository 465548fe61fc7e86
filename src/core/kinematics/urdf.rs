//! Robot descriptions from URDF (`urdf/*.urdf`, read with urdf-rs): the kinematic tree as
//! nalgebra isometries, forward kinematics of every link for the six UR joints (matched by
//! joint name, as in JointState), and the links' collision primitives.
//!
//! Supported joints: `fixed`, and `revolute`/`continuous` ones named as the UR arm joints
//! (`UR_JOINT_NAMES`); any other movable joint is an error (the gripper is modelled fixed,
//! fully open). Collision geometry: boxes, cylinders (URDF: along the local z axis) and
//! spheres; meshes are an error, so a description cannot silently lose its collision model.

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use thiserror::Error;

use super::ik::JointLimits;
use super::ur::{arm_joints, JointError, UR_JOINT_NAMES};

#[derive(Debug, Error)]
pub enum UrdfError {
    #[error("cannot read URDF {path}: {reason}")]
    Read { path: String, reason: String },
    #[error("URDF: {0}")]
    Invalid(String),
    #[error("URDF has no link or frame named '{0}'")]
    NoFrame(String),
    #[error(transparent)]
    Joints(#[from] JointError),
}

/// A collision primitive of one link, in that link's frame.
#[derive(Debug, Clone, PartialEq)]
pub enum GeomShape {
    /// Half extents along the local axes (m).
    Box {
        half_extents: [f64; 3],
    },
    /// Along the local z axis, centred on the origin (m).
    Cylinder {
        radius: f64,
        length: f64,
    },
    Sphere {
        radius: f64,
    },
}

/// One `<collision>` element.
#[derive(Debug, Clone, PartialEq)]
pub struct CollisionGeom {
    /// Index of the link it belongs to (`UrdfModel::link_name`).
    pub link: usize,
    /// Pose in the link frame.
    pub origin: Isometry3<f64>,
    pub shape: GeomShape,
}

#[derive(Debug, Clone, PartialEq)]
enum Motion {
    Fixed,
    /// Rotation about `axis` by arm joint `joint` (index into UR_JOINT_NAMES).
    Revolute {
        axis: Unit<Vector3<f64>>,
        joint: usize,
    },
}

#[derive(Debug, Clone, PartialEq)]
struct LinkNode {
    name: String,
    /// Parent link (always earlier in `links`); `None` for the root.
    parent: Option<usize>,
    /// Joint origin: the child frame at q = 0 in the parent frame.
    origin: Isometry3<f64>,
    motion: Motion,
}

/// A parsed robot description: links in topological order (root first).
#[derive(Debug, Clone, PartialEq)]
pub struct UrdfModel {
    pub name: String,
    links: Vec<LinkNode>,
    index: HashMap<String, usize>,
    /// Every collision primitive, by link.
    pub collisions: Vec<CollisionGeom>,
    /// Position limits of the six arm joints from the `<limit>` elements.
    pub limits: JointLimits,
}

/// URDF `rpy` (fixed-axis roll, pitch, yaw: R = Rz(y)·Ry(p)·Rx(r)) and `xyz` as an isometry.
pub fn urdf_pose(xyz: [f64; 3], rpy: [f64; 3]) -> Isometry3<f64> {
    let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rpy[2])
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), rpy[1])
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), rpy[0]);
    Isometry3::from_parts(Translation3::new(xyz[0], xyz[1], xyz[2]), r)
}

fn pose_of(p: &urdf_rs::Pose) -> Isometry3<f64> {
    urdf_pose(p.xyz.0, p.rpy.0)
}

impl UrdfModel {
    /// Reads and checks a URDF file.
    pub fn from_file(path: &Path) -> Result<Self, UrdfError> {
        let text = std::fs::read_to_string(path).map_err(|e| UrdfError::Read {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        Self::from_urdf_str(&text)
    }

    /// Parses URDF text.
    pub fn from_urdf_str(text: &str) -> Result<Self, UrdfError> {
        let robot =
            urdf_rs::read_from_string(text).map_err(|e| UrdfError::Invalid(e.to_string()))?;
        Self::from_robot(&robot)
    }

    fn from_robot(robot: &urdf_rs::Robot) -> Result<Self, UrdfError> {
        let link_names: Vec<&str> = robot.links.iter().map(|l| l.name.as_str()).collect();
        for (i, n) in link_names.iter().enumerate() {
            if link_names[..i].contains(n) {
                return Err(UrdfError::Invalid(format!("link '{n}' is defined twice")));
            }
        }
        let mut parent_joint: HashMap<&str, &urdf_rs::Joint> = HashMap::new();
        for j in &robot.joints {
            if !link_names.contains(&j.child.link.as_str())
                || !link_names.contains(&j.parent.link.as_str())
            {
                return Err(UrdfError::Invalid(format!(
                    "joint '{}' names a link that does not exist",
                    j.name
                )));
            }
            if parent_joint.insert(j.child.link.as_str(), j).is_some() {
                return Err(UrdfError::Invalid(format!(
                    "link '{}' has two parent joints",
                    j.child.link
                )));
            }
        }
        let roots: Vec<&str> =
            link_names.iter().copied().filter(|l| !parent_joint.contains_key(l)).collect();
        let [root] = roots[..] else {
            return Err(UrdfError::Invalid(format!("expected one root link, found {roots:?}")));
        };
        // Breadth-first from the root so parents precede children.
        let mut links = vec![LinkNode {
            name: root.to_string(),
            parent: None,
            origin: Isometry3::identity(),
            motion: Motion::Fixed,
        }];
        let mut index = HashMap::from([(root.to_string(), 0usize)]);
        let mut seen_joints = [false; 6];
        let mut limits = JointLimits::ur();
        let mut k = 0;
        while k < links.len() {
            let parent_name = links[k].name.clone();
            for j in robot.joints.iter().filter(|j| j.parent.link == parent_name) {
                let motion = match j.joint_type {
                    urdf_rs::JointType::Fixed => Motion::Fixed,
                    urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                        let Some(ji) = UR_JOINT_NAMES.iter().position(|n| *n == j.name) else {
                            return Err(UrdfError::Invalid(format!("movable joint '{}' is not a UR arm joint (supported: {UR_JOINT_NAMES:?})", j.name)));
                        };
                        if std::mem::replace(&mut seen_joints[ji], true) {
                            return Err(UrdfError::Invalid(format!(
                                "joint '{}' appears twice",
                                j.name
                            )));
                        }
                        let a = Vector3::from(j.axis.xyz.0);
                        let n = a.norm();
                        if n.is_nan() || n <= 1e-9 {
                            return Err(UrdfError::Invalid(format!(
                                "joint '{}' has a zero axis",
                                j.name
                            )));
                        }
                        if j.joint_type == urdf_rs::JointType::Revolute
                            && j.limit.lower.is_finite()
                            && j.limit.upper.is_finite()
                        {
                            limits.lower[ji] = j.limit.lower;
                            limits.upper[ji] = j.limit.upper;
                        }
                        Motion::Revolute { axis: Unit::new_normalize(a), joint: ji }
                    }
                    ref other => {
                        return Err(UrdfError::Invalid(format!(
                            "joint '{}' has unsupported type {other:?}",
                            j.name
                        )))
                    }
                };
                index.insert(j.child.link.clone(), links.len());
                links.push(LinkNode {
                    name: j.child.link.clone(),
                    parent: Some(k),
                    origin: pose_of(&j.origin),
                    motion,
                });
            }
            k += 1;
        }
        if links.len() != link_names.len() {
            return Err(UrdfError::Invalid(
                "the joints do not connect every link to the root (a cycle?)".into(),
            ));
        }
        if let Some(missing) = (0..6).find(|i| !seen_joints[*i]) {
            return Err(UrdfError::Invalid(format!(
                "no joint named '{}'",
                UR_JOINT_NAMES[missing]
            )));
        }
        let mut collisions = Vec::new();
        for l in &robot.links {
            let li = *index.get(&l.name).ok_or_else(|| {
                UrdfError::Invalid(format!("link '{}' is not connected to the root", l.name))
            })?;
            for c in &l.collision {
                let shape = match &c.geometry {
                    urdf_rs::Geometry::Box { size } => GeomShape::Box {
                        half_extents: [size.0[0] / 2.0, size.0[1] / 2.0, size.0[2] / 2.0],
                    },
                    urdf_rs::Geometry::Cylinder { radius, length } => {
                        GeomShape::Cylinder { radius: *radius, length: *length }
                    }
                    urdf_rs::Geometry::Sphere { radius } => GeomShape::Sphere { radius: *radius },
                    other => {
                        return Err(UrdfError::Invalid(format!(
                            "link '{}': unsupported collision geometry {other:?}",
                            l.name
                        )))
                    }
                };
                collisions.push(CollisionGeom { link: li, origin: pose_of(&c.origin), shape });
            }
        }
        Ok(Self { name: robot.name.clone(), links, index, collisions, limits })
    }

    /// Number of links.
    pub fn len(&self) -> usize {
        self.links.len()
    }

    /// Always false: a valid model has at least its root link.
    pub fn is_empty(&self) -> bool {
        self.links.is_empty()
    }

    pub fn link_name(&self, i: usize) -> &str {
        &self.links[i].name
    }

    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.index.get(name).copied()
    }

    /// Parent link index (`None` for the root).
    pub fn parent(&self, i: usize) -> Option<usize> {
        self.links[i].parent
    }

    /// Whether link `i` is the link named `ancestor` or below it (false if there is none).
    pub fn descends_from(&self, i: usize, ancestor: &str) -> bool {
        let Some(a) = self.link_index(ancestor) else { return false };
        let mut cur = Some(i);
        while let Some(c) = cur {
            if c == a {
                return true;
            }
            cur = self.links[c].parent;
        }
        false
    }

    /// Movable joints between the root and link `i` (0 for the base, 6 for the flange).
    pub fn joint_depth(&self, i: usize) -> usize {
        let mut n = 0;
        let mut cur = Some(i);
        while let Some(c) = cur {
            if matches!(self.links[c].motion, Motion::Revolute { .. }) {
                n += 1;
            }
            cur = self.links[c].parent;
        }
        n
    }

    /// Every link's pose in the root frame at arm joints `q` (UR_JOINT_NAMES order).
    pub fn link_poses(&self, q: &[f64; 6]) -> Vec<Isometry3<f64>> {
        let mut out: Vec<Isometry3<f64>> = Vec::with_capacity(self.links.len());
        for l in &self.links {
            let parent = l.parent.map_or(Isometry3::identity(), |p| out[p]);
            let local = match &l.motion {
                Motion::Fixed => l.origin,
                Motion::Revolute { axis, joint } => {
                    l.origin * UnitQuaternion::from_axis_angle(axis, q[*joint])
                }
            };
            out.push(parent * local);
        }
        out
    }

    /// Pose of the named link in the root frame.
    pub fn frame_pose(&self, name: &str, q: &[f64; 6]) -> Result<Isometry3<f64>, UrdfError> {
        let i = self.link_index(name).ok_or_else(|| UrdfError::NoFrame(name.to_string()))?;
        Ok(self.link_poses(q)[i])
    }

    /// Pose of the named frame from a JointState-like (names, positions) pair, joints matched
    /// by name: the policy's proprioception when `frame` is the TCP.
    pub fn frame_from_joint_state(
        &self,
        frame: &str,
        names: &[String],
        positions: &[f64],
    ) -> Result<Isometry3<f64>, UrdfError> {
        let q = arm_joints(names, positions)?;
        self.frame_pose(frame, &q)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::kinematics::ur::{UrKinematics, UrModel};
    use std::f64::consts::PI;

    fn load(name: &str) -> UrdfModel {
        UrdfModel::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("urdf").join(name))
            .expect("shipped URDF loads")
    }

    fn rnd_q(seed: &mut u64) -> [f64; 6] {
        let mut q = [0.0; 6];
        for v in &mut q {
            *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            *v = ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 * PI - PI;
        }
        q
    }

    #[test]
    fn urdf_fk_equals_the_dh_closed_form_for_random_configurations() {
        for (file, model) in [("ur5.urdf", UrModel::Ur5), ("ur5e_2f85.urdf", UrModel::Ur5e)] {
            let m = load(file);
            let flange = UrKinematics::new(model, 0.0);
            let tcp = UrKinematics::new(model, 0.152);
            let mut seed = 11;
            let (mut max_dt, mut max_dr) = (0.0f64, 0.0f64);
            for _ in 0..500 {
                let q = rnd_q(&mut seed);
                for (frame, k) in [("tool0", &flange), ("tcp", &tcp)] {
                    let (dt, dr) = crate::core::kinematics::ik::pose_error(
                        &m.frame_pose(frame, &q).unwrap(),
                        &k.tcp_in_base_link(&q),
                    );
                    max_dt = max_dt.max(dt);
                    max_dr = max_dr.max(dr);
                }
                // The controller's `base` frame is Rz(π) of base_link, whatever q.
                let (dt, dr) = crate::core::kinematics::ik::pose_error(
                    &m.frame_pose("base", &q).unwrap(),
                    &UrKinematics::base_link_from_base(),
                );
                assert!(dt < 1e-12 && dr < 1e-12);
            }
            assert!(max_dt < 1e-9 && max_dr < 1e-9, "{file}: {max_dt:e} m {max_dr:e} rad");
        }
    }

    #[test]
    fn structure_limits_and_collision_model() {
        let m = load("ur5e_2f85.urdf");
        assert_eq!(m.link_name(0), "base_link");
        assert_eq!(m.joint_depth(m.link_index("tool0").unwrap()), 6);
        assert_eq!(m.joint_depth(m.link_index("base_link_inertia").unwrap()), 0);
        assert_eq!(m.limits, JointLimits::ur());
        let gripper = m.link_index("robotiq_2f85").unwrap();
        assert_eq!(m.collisions.iter().filter(|c| c.link == gripper).count(), 4);
        assert!(m.collisions.iter().any(|c| matches!(c.shape, GeomShape::Cylinder { .. })));
        // The TCP frame sits between the finger boxes.
        let tcp = m.link_index("tcp").unwrap();
        let q = [0.0; 6];
        let poses = m.link_poses(&q);
        let tool0 = poses[m.link_index("tool0").unwrap()];
        let fingers: Vec<_> = m
            .collisions
            .iter()
            .filter(|c| {
                c.link == gripper
                    && matches!(c.shape, GeomShape::Box { half_extents } if half_extents[0] < 0.02)
            })
            .collect();
        assert_eq!(fingers.len(), 2);
        let mid =
            (fingers[0].origin.translation.vector + fingers[1].origin.translation.vector) / 2.0;
        let tcp_local = tool0.inverse() * poses[tcp];
        assert!((mid.xy() - tcp_local.translation.vector.xy()).norm() < 1e-12);
    }

    #[test]
    fn joints_come_from_joint_state_by_name() {
        let m = load("ur5.urdf");
        let names: Vec<String> = [
            "finger_joint",
            "wrist_3_joint",
            "elbow_joint",
            "shoulder_pan_joint",
            "wrist_2_joint",
            "shoulder_lift_joint",
            "wrist_1_joint",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let pos = [0.8, 0.6, 0.3, 0.1, 0.5, -1.2, 0.4];
        let q = [0.1, -1.2, 0.3, 0.4, 0.5, 0.6];
        let got = m.frame_from_joint_state("tcp", &names, &pos).unwrap();
        let want = m.frame_pose("tcp", &q).unwrap();
        assert!(crate::core::kinematics::ik::pose_error(&got, &want).0 < 1e-15);
        assert!(matches!(
            m.frame_from_joint_state("tcp", &names[..2], &pos[..2]),
            Err(UrdfError::Joints(_))
        ));
        assert!(matches!(m.frame_pose("nope", &q), Err(UrdfError::NoFrame(_))));
    }

    #[test]
    fn malformed_descriptions_are_errors() {
        assert!(UrdfModel::from_urdf_str("<robot name='x'><link name='a'/></robot>")
            .unwrap_err()
            .to_string()
            .contains("shoulder_pan_joint"));
        let prismatic = "<robot name='x'><link name='a'/><link name='b'/><joint name='p' type='prismatic'><parent link='a'/><child link='b'/><limit lower='0' upper='1' effort='1' velocity='1'/></joint></robot>";
        assert!(UrdfModel::from_urdf_str(prismatic)
            .unwrap_err()
            .to_string()
            .contains("unsupported"));
        assert!(UrdfModel::from_urdf_str("not xml").is_err());
        assert!(UrdfModel::from_urdf_str(
            "<robot name='x'><link name='a'/><link name='a'/></robot>"
        )
        .unwrap_err()
        .to_string()
        .contains("twice"));
    }
}
