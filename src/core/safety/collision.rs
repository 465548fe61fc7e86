//! Gripper-vs-scene-cloud collision: a box model of the gripper in the TCP frame (parry3d
//! cuboids) against the cloud as a set of points, each inflated to a ball of the margin
//! radius (a point collides when its distance to a gripper box is below the margin).
//!
//! The cloud is indexed once per decision in a uniform grid (`PointGrid`); each query only
//! visits the cells under the gripper's world AABB.

use nalgebra::{Isometry3, Point3, Vector3};
use parry3d::math::Vector as PVec;
use parry3d::query::PointQuery;
use parry3d::shape::Cuboid;

use crate::core::cloud::PointGrid;

/// One axis-aligned box of the gripper model, in the TCP frame.
#[derive(Debug, Clone, PartialEq)]
pub struct GripperBox {
    pub name: &'static str,
    pub center: [f64; 3],
    pub half_extents: [f64; 3],
}

/// Boxes for the gripper in the TCP frame (z = approach direction, out of the flange; the
/// fingers close along x).
#[derive(Debug, Clone, PartialEq)]
pub struct GripperModel {
    pub boxes: Vec<GripperBox>,
}

impl GripperModel {
    /// Robotiq 2F-85, fully open, with the TCP 0.152 m from tool0 (between the pads): boxes
    /// enclosing the collision meshes of the simulated cell's model (measured in MuJoCo).
    /// palm: coupling + base; linkage: drivers, couplers, spring links; fingers: followers + pads.
    pub fn robotiq_2f85() -> Self {
        let b = |name, lo: [f64; 3], hi: [f64; 3]| GripperBox {
            name,
            center: [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2])],
            half_extents: [0.5 * (hi[0] - lo[0]), 0.5 * (hi[1] - lo[1]), 0.5 * (hi[2] - lo[2])],
        };
        Self {
            boxes: vec![
                b("palm", [-0.0425, -0.0375, -0.152], [0.0425, 0.0375, -0.051]),
                b("linkage", [-0.0745, -0.0195, -0.097], [0.0745, 0.0195, -0.031]),
                b("left finger", [-0.0745, -0.011, -0.049], [-0.0425, 0.011, 0.0085]),
                b("right finger", [0.0425, -0.011, -0.049], [0.0745, 0.011, 0.0085]),
            ],
        }
    }

    /// Largest distance from the TCP to any point of the model (m).
    pub fn reach(&self) -> f64 {
        self.corners(&Isometry3::identity()).map(|c| c.coords.norm()).fold(0.0, f64::max)
    }

    /// World-frame corners of every box at TCP pose `tcp`.
    pub fn corners(&self, tcp: &Isometry3<f64>) -> impl Iterator<Item = Point3<f64>> + '_ {
        let tcp = *tcp;
        self.boxes.iter().flat_map(move |b| {
            (0..8).map(move |i| {
                let s = |k: usize| if i >> k & 1 == 1 { 1.0 } else { -1.0 };
                tcp * Point3::new(
                    b.center[0] + s(0) * b.half_extents[0],
                    b.center[1] + s(1) * b.half_extents[1],
                    b.center[2] + s(2) * b.half_extents[2],
                )
            })
        })
    }

    /// Signed distance from a TCP-frame point to the nearest box (negative inside), with the box.
    fn distance_local(&self, cuboids: &[Cuboid], p: &Point3<f64>) -> (f64, usize) {
        let mut best = (f64::INFINITY, 0);
        for (i, (b, c)) in self.boxes.iter().zip(cuboids).enumerate() {
            let local = PVec::new(
                (p.x - b.center[0]) as f32,
                (p.y - b.center[1]) as f32,
                (p.z - b.center[2]) as f32,
            );
            let d = c.distance_to_local_point(local, false) as f64;
            if d < best.0 {
                best = (d, i);
            }
        }
        best
    }

    /// The bounds of every box in the TCP frame, grown by `pad`.
    fn local_bounds(&self, pad: f64) -> ([f64; 3], [f64; 3]) {
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for b in &self.boxes {
            for a in 0..3 {
                lo[a] = lo[a].min(b.center[a] - b.half_extents[a] - pad);
                hi[a] = hi[a].max(b.center[a] + b.half_extents[a] + pad);
            }
        }
        (lo, hi)
    }

    fn cuboids(&self, pad: f64) -> Vec<Cuboid> {
        self.boxes
            .iter()
            .map(|b| {
                Cuboid::new(PVec::new(
                    (b.half_extents[0] + pad) as f32,
                    (b.half_extents[1] + pad) as f32,
                    (b.half_extents[2] + pad) as f32,
                ))
            })
            .collect()
    }
}

/// Capsules (segment ends in `base_link`, radius) around the UR arm's links at joints `q`,
/// built on the DH frames: base column, shoulder, upper arm (offset along the shoulder-lift
/// axis by ≈ d4, where the real links sit), elbow, forearm and the three wrist links. Radii
/// enclose the UR5/UR5e link tubes; used to drop the arm's own points from the cloud.
pub fn arm_capsules(
    kin: &crate::core::kinematics::ur::UrKinematics,
    q: &[f64; 6],
) -> Vec<(Point3<f64>, Point3<f64>, f64)> {
    let bl = crate::core::kinematics::ur::UrKinematics::base_link_from_base();
    let f = kin.dh.frames_in_base(q);
    let o = |i: usize| bl * Point3::from(f[i].translation.vector);
    let z1 = bl * (f[1].rotation * Vector3::z());
    let lateral = z1 * (kin.dh.d[3] + 0.005);
    vec![
        (o(0), o(1), 0.08),
        (o(1), o(1) + lateral, 0.075),
        (o(1) + lateral, o(2) + lateral, 0.075),
        (o(2) + lateral, o(2), 0.065),
        (o(2), o(3), 0.06),
        (o(3), o(4), 0.055),
        (o(4), o(5), 0.055),
        (o(5), o(6), 0.055),
    ]
}

fn segment_distance(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let ab = b - a;
    let t = if ab.norm_squared() > 0.0 {
        ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * t)).norm()
}

/// What the robot's own points in the cloud are, at its current pose.
#[derive(Debug, Clone)]
pub struct SelfFilter {
    pub tcp: Isometry3<f64>,
    pub arm: Vec<(Point3<f64>, Point3<f64>, f64)>,
    /// Extra distance around the gripper boxes and arm capsules (m).
    pub padding: f64,
    /// Points within this radius of the current TCP are what it holds (m).
    pub grasp_radius: f64,
}

/// A cloud point that the gripper at the target would hit.
#[derive(Debug, Clone, PartialEq)]
pub struct Contact {
    pub part: &'static str,
    pub point: [f32; 3],
    /// Distance from the point to the gripper box (m; negative = inside).
    pub distance_m: f64,
}

/// The scene cloud prepared for gripper collision queries.
#[derive(Debug, Clone)]
pub struct Obstacles {
    grid: PointGrid,
}

/// Cell edge of the obstacle grid (m): fine enough that a gripper a few centimetres above a
/// dense surface visits none of its cells.
const CELL_M: f64 = 0.02;

/// The world AABB of `corners`, grown by `pad` on every side.
fn aabb(corners: impl Iterator<Item = Point3<f64>>, pad: f64) -> ([f64; 3], [f64; 3]) {
    let (mut lo, mut hi) = (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY));
    for c in corners {
        lo = lo.inf(&c.coords);
        hi = hi.sup(&c.coords);
    }
    lo -= Vector3::repeat(pad);
    hi += Vector3::repeat(pad);
    ([lo.x, lo.y, lo.z], [hi.x, hi.y, hi.z])
}

fn point(p: &[f32; 3]) -> Point3<f64> {
    Point3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

impl Obstacles {
    /// Indexes the finite points of `xyz` inside the box `lo..=hi` (where a gripper at an
    /// allowed target can reach) except those the robot itself accounts for (with a
    /// `SelfFilter`): points within its padding of the gripper model at the current TCP or of
    /// the arm capsules (the robot seen by the camera), or within its grasp radius of the
    /// current TCP (what it holds). `None` keeps every point.
    ///
    /// The grid is built from every point in one pass; the robot's points are then dropped
    /// cell by cell under each part's bounding box, so the cost of the filter follows the
    /// points near the robot, not the cloud.
    pub fn new(
        xyz: &[[f32; 3]],
        lo: [f64; 3],
        hi: [f64; 3],
        gripper: &GripperModel,
        filter: Option<&SelfFilter>,
    ) -> Self {
        let mut grid = PointGrid::new(xyz, CELL_M, lo, hi);
        if let Some(f) = filter {
            let inv = f.tcp.inverse();
            let c = f.tcp.translation.vector;
            let (glo, ghi) = aabb(gripper.corners(&f.tcp), f.padding);
            let cuboids = gripper.cuboids(0.0);
            grid.retain_near(glo, ghi, |p| {
                gripper.distance_local(&cuboids, &(inv * point(p))).0 >= f.padding
            });
            let r = f.grasp_radius;
            grid.retain_near([c.x - r, c.y - r, c.z - r], [c.x + r, c.y + r, c.z + r], |p| {
                (point(p).coords - c).norm() >= r
            });
            for (a, b, radius) in &f.arm {
                let (alo, ahi) = aabb([*a, *b].into_iter(), radius + f.padding);
                grid.retain_near(alo, ahi, |p| {
                    segment_distance(&point(p), a, b) >= radius + f.padding
                });
            }
        }
        Self { grid }
    }

    /// Points kept as obstacles.
    pub fn len(&self) -> usize {
        self.grid.len()
    }

    pub fn is_empty(&self) -> bool {
        self.grid.is_empty()
    }

    /// The first obstacle point closer than `margin` to the gripper at `tcp`, ignoring points
    /// within `grasp_radius` of the TCP (the object being grasped between the fingers).
    pub fn first_contact(
        &self,
        gripper: &GripperModel,
        tcp: &Isometry3<f64>,
        margin: f64,
        grasp_radius: f64,
    ) -> Option<Contact> {
        if self.grid.is_empty() {
            return None;
        }
        let (lo, hi) = aabb(gripper.corners(tcp), margin.max(0.0));
        let cuboids = gripper.cuboids(0.0);
        let inv = tcp.inverse();
        // The boxes' bounds in the TCP frame: a cheap first test for most visited points.
        let (llo, lhi) = gripper.local_bounds(margin.max(0.0));
        self.grid.find_near(lo, hi, |p| {
            let local = inv * point(p);
            if (0..3).any(|a| local[a] < llo[a] || local[a] > lhi[a])
                || local.coords.norm() < grasp_radius
            {
                return None;
            }
            let (d, bi) = gripper.distance_local(&cuboids, &local);
            (d < margin).then(|| Contact { part: gripper.boxes[bi].name, point: *p, distance_m: d })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use std::f64::consts::{FRAC_PI_2, PI};

    /// TCP at `p`, approach (tool z) pointing straight down.
    fn down(p: [f64; 3]) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI),
        )
    }

    #[test]
    fn finger_contact_and_margin() {
        let g = GripperModel::robotiq_2f85();
        let tcp = down([0.5, 0.0, 0.2]);
        // Tool x stays world x under Rx(π): right finger spans world x 0.5425..0.5745.
        let inside = [[0.56f32, 0.0, 0.2]];
        let o = Obstacles::new(&inside, [-10.0; 3], [10.0; 3], &g, None);
        let c = o.first_contact(&g, &tcp, 0.005, 0.03).expect("point inside the right finger");
        assert_eq!(c.part, "right finger");
        assert!(c.distance_m < 0.0);
        // 8 mm beyond the finger's outer face: clear with a 5 mm margin, hit with 10 mm.
        let near = [[0.5745f32 + 0.008, 0.0, 0.2]];
        let o = Obstacles::new(&near, [-10.0; 3], [10.0; 3], &g, None);
        assert!(o.first_contact(&g, &tcp, 0.005, 0.03).is_none());
        assert!(o.first_contact(&g, &tcp, 0.010, 0.03).is_some());
        // The palm's far corner: |(0.0425, 0.0375, 0.152)|.
        assert!(
            (g.reach() - (0.0425f64.powi(2) + 0.0375f64.powi(2) + 0.152f64.powi(2)).sqrt()).abs()
                < 1e-12
        );
    }

    #[test]
    fn grasped_object_between_fingers_is_not_a_collision_but_the_palm_is() {
        let g = GripperModel::robotiq_2f85();
        let tcp = down([0.5, 0.0, 0.1]);
        // A 4 cm cube centred on the TCP, sampled on a 5 mm lattice.
        let mut cube = Vec::new();
        for i in -4..=4 {
            for j in -4..=4 {
                for k in -4..=4 {
                    cube.push([0.5 + i as f32 * 0.005, j as f32 * 0.005, 0.1 + k as f32 * 0.005]);
                }
            }
        }
        let o = Obstacles::new(&cube, [-10.0; 3], [10.0; 3], &g, None);
        assert!(o.first_contact(&g, &tcp, 0.005, 0.04).is_none());
        // A 7.8 cm wide object: its faces are 3.5 mm from the finger pads, inside the margin,
        // and only the grasp-region exclusion makes the grasp acceptable.
        let wide = [[0.5 - 0.039f32, 0.0, 0.1], [0.5 + 0.039f32, 0.0, 0.1]];
        let o_wide = Obstacles::new(&wide, [-10.0; 3], [10.0; 3], &g, None);
        assert!(o_wide.first_contact(&g, &tcp, 0.005, 0.04).is_none());
        let c = o_wide
            .first_contact(&g, &tcp, 0.005, 0.0)
            .expect("without the exclusion the pads touch it");
        assert!(c.part.ends_with("finger"), "{c:?}");
        // The same cube 8 cm higher is inside the linkage/palm (tool −z is world +z).
        let tcp_low = down([0.5, 0.0, 0.1 - 0.08]);
        let c = o.first_contact(&g, &tcp_low, 0.005, 0.04).expect("palm hits the cube");
        assert!(c.part == "linkage" || c.part == "palm", "{c:?}");
    }

    #[test]
    fn self_filter_drops_the_current_gripper() {
        let g = GripperModel::robotiq_2f85();
        let cur = down([0.5, 0.0, 0.3]);
        // Points on the current gripper's boxes (the camera sees the robot).
        let pts: Vec<[f32; 3]> =
            g.corners(&cur).map(|c| [c.x as f32, c.y as f32, c.z as f32]).collect();
        let all = Obstacles::new(&pts, [-10.0; 3], [10.0; 3], &g, None);
        assert_eq!(all.len(), pts.len());
        let f = SelfFilter { tcp: cur, arm: vec![], padding: 0.01, grasp_radius: 0.03 };
        let filtered = Obstacles::new(&pts, [-10.0; 3], [10.0; 3], &g, Some(&f));
        assert_eq!(filtered.len(), 0);
        // Staying put is then not a collision with itself.
        assert!(filtered.first_contact(&g, &cur, 0.005, 0.03).is_none());
        assert!(all.first_contact(&g, &cur, 0.005, 0.03).is_some());
    }

    #[test]
    fn arm_capsules_cover_the_arm_and_filter_its_points_only() {
        use crate::core::kinematics::ur::{UrKinematics, UrModel};
        let k = UrKinematics::new(UrModel::Ur5e, 0.152);
        let q = [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0];
        let caps = arm_capsules(&k, &q);
        // Consecutive capsules join, and the last ends at the flange.
        for w in caps.windows(2) {
            assert!((w[0].1 - w[1].0).norm() < 1e-12);
        }
        let flange = k.tcp_in_base_link(&q) * Point3::new(0.0, 0.0, -0.152);
        assert!((caps.last().unwrap().1 - flange).norm() < 1e-9);
        // At home the upper arm stands up from the shoulder: a point 0.3 m up the shoulder
        // column (offset by the lateral link offset) is the arm; a point 0.3 m in front is not.
        let g = GripperModel::robotiq_2f85();
        let tcp = k.tcp_in_base_link(&q);
        let f = SelfFilter { tcp, arm: caps.clone(), padding: 0.02, grasp_radius: 0.04 };
        let up = caps[2].0 + (caps[2].1 - caps[2].0) * 0.5;
        let pts = [[up.x as f32, up.y as f32, up.z as f32], [0.8, -0.3, 0.1]];
        let o = Obstacles::new(&pts, [-10.0; 3], [10.0; 3], &g, Some(&f));
        assert_eq!(o.len(), 1);
        // The kept point is inside the palm of a gripper 10 cm above it.
        assert_eq!(
            o.first_contact(&g, &Isometry3::translation(0.8, -0.3, 0.2), 0.0, 0.0).map(|c| c.part),
            Some("palm")
        );
    }
}
