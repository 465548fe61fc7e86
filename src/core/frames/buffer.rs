//! A transform tree with history, as tf2's buffer keeps it: each child frame has one parent;
//! static transforms hold forever, dynamic ones keep `history_s` of samples and are
//! interpolated (lerp + slerp) at the asked stamp. A lookup chains the edges through the
//! frames' nearest common ancestor. No extrapolation: a stamp outside an edge's samples is an
//! error naming the edge, as in tf2.

use std::collections::{HashMap, VecDeque};

use nalgebra::{Isometry3, Translation3};
use thiserror::Error;

/// Stamps are nanoseconds on the publisher's clock; 0 asks for the newest sample (tf2's
/// `Time(0)`).
pub const LATEST: i64 = 0;

/// Samples kept per dynamic edge, whatever its rate (a flood cannot grow the buffer).
const MAX_SAMPLES_PER_EDGE: usize = 10_000;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum TfError {
    #[error("no transform from '{source_frame}' to '{target_frame}': frame '{frame}' has never been published on /tf or /tf_static")]
    UnknownFrame { frame: String, source_frame: String, target_frame: String },
    #[error("no transform from '{source_frame}' to '{target_frame}': the two frames are not connected (their roots are '{source_root}' and '{target_root}')")]
    NotConnected {
        source_frame: String,
        target_frame: String,
        source_root: String,
        target_root: String,
    },
    #[error("no transform from '{source_frame}' to '{target_frame}' at {stamp_s:.3} s: '{parent}' -> '{child}' is known only for {earliest_s:.3} ..= {latest_s:.3} s (tf history {history_s} s)")]
    Extrapolation {
        source_frame: String,
        target_frame: String,
        parent: String,
        child: String,
        stamp_s: f64,
        earliest_s: f64,
        latest_s: f64,
        history_s: f64,
    },
    #[error("transform '{parent}' -> '{child}' refused: {reason}")]
    Invalid { parent: String, child: String, reason: &'static str },
}

impl TfError {
    /// True when the stamp is newer than a moving frame's newest transform: waiting may help.
    pub fn awaits_newer_transform(&self) -> bool {
        matches!(self, TfError::Extrapolation { stamp_s, latest_s, .. } if stamp_s > latest_s)
    }
}

#[derive(Debug, Clone)]
enum Samples {
    Static(Isometry3<f64>),
    /// Sorted by stamp, strictly increasing.
    Dynamic(VecDeque<(i64, Isometry3<f64>)>),
}

#[derive(Debug, Clone)]
struct Edge {
    parent: String,
    samples: Samples,
}

/// The frames' tree; `parent_from_child` transforms per edge.
#[derive(Debug, Clone)]
pub struct TfBuffer {
    history_ns: i64,
    edges: HashMap<String, Edge>,
}

impl TfBuffer {
    /// A buffer keeping `history_s` of each dynamic transform.
    pub fn new(history_s: f64) -> Self {
        Self { history_ns: (history_s.max(0.0) * 1e9) as i64, edges: HashMap::new() }
    }

    /// The history kept, seconds (infinite for a buffer that forgets nothing, as offline).
    pub fn history_s(&self) -> f64 {
        if self.history_ns == i64::MAX {
            f64::INFINITY
        } else {
            self.history_ns as f64 * 1e-9
        }
    }

    /// Frames known (every parent and child), sorted.
    pub fn frames(&self) -> Vec<String> {
        let mut v: Vec<String> =
            self.edges.iter().flat_map(|(c, e)| [c.clone(), e.parent.clone()]).collect();
        v.sort();
        v.dedup();
        v
    }

    /// Adds `parent_from_child` at `stamp_ns` (ignored for a static one). A child that gets a
    /// new parent, or turns from static to dynamic or back, starts over with this sample.
    /// Ok(true) when this made a new edge of the tree (worth a log line).
    pub fn insert(
        &mut self,
        parent: &str,
        child: &str,
        stamp_ns: i64,
        parent_from_child: Isometry3<f64>,
        is_static: bool,
    ) -> Result<bool, TfError> {
        let invalid = |reason| TfError::Invalid {
            parent: parent.to_string(),
            child: child.to_string(),
            reason,
        };
        if parent.is_empty() || child.is_empty() {
            return Err(invalid("a frame name is empty"));
        }
        if parent == child {
            return Err(invalid("a frame cannot be its own parent"));
        }
        let finite = parent_from_child.translation.vector.iter().all(|v| v.is_finite())
            && parent_from_child.rotation.coords.iter().all(|v| v.is_finite());
        if !finite {
            return Err(invalid("not finite"));
        }
        if self.would_loop(parent, child) {
            return Err(invalid("it would close a loop in the tree"));
        }
        let edge = self.edges.get_mut(child).filter(|e| e.parent == parent);
        match (edge, is_static) {
            (Some(e), false) if matches!(e.samples, Samples::Dynamic(_)) => {
                let Samples::Dynamic(s) = &mut e.samples else { unreachable!() };
                let at = s.partition_point(|(t, _)| *t < stamp_ns);
                match s.get(at) {
                    Some((t, _)) if *t == stamp_ns => s[at].1 = parent_from_child,
                    _ => s.insert(at, (stamp_ns, parent_from_child)),
                }
                let newest = s.back().map_or(stamp_ns, |(t, _)| *t);
                while s.len() > MAX_SAMPLES_PER_EDGE
                    || s.front().is_some_and(|(t, _)| newest - *t > self.history_ns && s.len() > 1)
                {
                    s.pop_front();
                }
                Ok(false)
            }
            _ => {
                let samples = if is_static {
                    Samples::Static(parent_from_child)
                } else {
                    Samples::Dynamic(VecDeque::from([(stamp_ns, parent_from_child)]))
                };
                let old = self
                    .edges
                    .insert(child.to_string(), Edge { parent: parent.to_string(), samples });
                Ok(old.is_none_or(|e| {
                    e.parent != parent || matches!(e.samples, Samples::Static(_)) != is_static
                }))
            }
        }
    }

    /// True when `child` is `parent` or one of its ancestors (an edge parent -> child would
    /// close a loop).
    fn would_loop(&self, parent: &str, child: &str) -> bool {
        let mut f = parent;
        for _ in 0..=self.edges.len() {
            if f == child {
                return true;
            }
            match self.edges.get(f) {
                Some(e) => f = &e.parent,
                None => return false,
            }
        }
        true
    }

    /// `target_from_source` at `stamp_ns` ([`LATEST`]: each edge's newest sample).
    pub fn lookup(
        &self,
        target_frame: &str,
        source_frame: &str,
        stamp_ns: i64,
    ) -> Result<Isometry3<f64>, TfError> {
        if target_frame == source_frame {
            return Ok(Isometry3::identity());
        }
        for f in [target_frame, source_frame] {
            if !self.edges.contains_key(f) && !self.edges.values().any(|e| e.parent == f) {
                return Err(TfError::UnknownFrame {
                    frame: f.to_string(),
                    source_frame: source_frame.into(),
                    target_frame: target_frame.into(),
                });
            }
        }
        let up_source = self.chain_to_root(source_frame);
        let up_target = self.chain_to_root(target_frame);
        let source_root = up_source.last().map_or(source_frame, |c| c.as_str());
        let target_root = up_target.last().map_or(target_frame, |c| c.as_str());
        if source_root != target_root {
            return Err(TfError::NotConnected {
                source_frame: source_frame.into(),
                target_frame: target_frame.into(),
                source_root: source_root.into(),
                target_root: target_root.into(),
            });
        }
        // The chains list the frames from the start up to the root; cut both at the first frame
        // they share.
        let ancestor = up_source
            .iter()
            .find(|f| up_target.contains(f))
            .map(String::as_str)
            .unwrap_or(source_root);
        let transform_up = |chain: &[String]| -> Result<Isometry3<f64>, TfError> {
            // parent_from_child applied from the frame up: acc = child_from_frame.
            let mut ancestor_from_frame = Isometry3::identity();
            for child in chain.iter().take_while(|f| f.as_str() != ancestor) {
                let edge = &self.edges[child];
                let parent_from_child =
                    self.sample(edge, stamp_ns).map_err(|(earliest_ns, latest_ns)| {
                        TfError::Extrapolation {
                            source_frame: source_frame.into(),
                            target_frame: target_frame.into(),
                            parent: edge.parent.clone(),
                            child: child.clone(),
                            stamp_s: stamp_ns as f64 * 1e-9,
                            earliest_s: earliest_ns as f64 * 1e-9,
                            latest_s: latest_ns as f64 * 1e-9,
                            history_s: self.history_s(),
                        }
                    })?;
                ancestor_from_frame = parent_from_child * ancestor_from_frame;
            }
            Ok(ancestor_from_frame)
        };
        let ancestor_from_source = transform_up(&up_source)?;
        let ancestor_from_target = transform_up(&up_target)?;
        Ok(ancestor_from_target.inverse() * ancestor_from_source)
    }

    /// The frames from `frame` up to its root, `frame` first.
    fn chain_to_root(&self, frame: &str) -> Vec<String> {
        let mut out = vec![frame.to_string()];
        let mut f = frame;
        while let Some(e) = self.edges.get(f) {
            if out.len() > self.edges.len() + 1 {
                break; // cannot happen: insert refuses loops
            }
            out.push(e.parent.clone());
            f = &e.parent;
        }
        out
    }

    /// The edge's transform at `stamp_ns`, or the stamps it is known for.
    fn sample(&self, edge: &Edge, stamp_ns: i64) -> Result<Isometry3<f64>, (i64, i64)> {
        let s = match &edge.samples {
            Samples::Static(t) => return Ok(*t),
            Samples::Dynamic(s) => s,
        };
        // A dynamic edge always holds at least its first sample.
        let (Some(&(t0, first)), Some(&(t1, last))) = (s.front(), s.back()) else {
            return Err((0, 0));
        };
        if stamp_ns == LATEST || stamp_ns == t1 {
            return Ok(last);
        }
        if stamp_ns == t0 {
            return Ok(first);
        }
        if stamp_ns < t0 || stamp_ns > t1 {
            return Err((t0, t1));
        }
        let at = s.partition_point(|(t, _)| *t <= stamp_ns);
        let (ta, a) = s[at - 1];
        let (tb, b) = s[at];
        let w = (stamp_ns - ta) as f64 / (tb - ta) as f64;
        let translation = a.translation.vector.lerp(&b.translation.vector, w);
        let rotation = a.rotation.slerp(&b.rotation, w);
        Ok(Isometry3::from_parts(Translation3::from(translation), rotation))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, UnitQuaternion, Vector3};

    fn iso(t: [f64; 3], axis: [f64; 3], angle: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_axis_angle(
                &nalgebra::Unit::new_normalize(Vector3::from(axis)),
                angle,
            ),
        )
    }

    #[test]
    fn chains_through_the_common_ancestor_in_both_directions() {
        // base_link -> camera_link -> optical, base_link -> tool0.
        let mut b = TfBuffer::new(10.0);
        let base_from_cam = iso([1.0, 0.2, 0.5], [0.0, 1.0, 0.0], 0.4);
        let cam_from_opt = iso([0.0, 0.0, 0.0], [1.0, -1.0, 1.0], 2.0 * std::f64::consts::PI / 3.0);
        let base_from_tool = iso([0.3, -0.1, 0.4], [0.0, 0.0, 1.0], 1.0);
        assert!(b.insert("base_link", "camera_link", 5, base_from_cam, true).unwrap(), "new edge");
        assert!(!b.insert("base_link", "camera_link", 6, base_from_cam, true).unwrap(), "known");
        b.insert("camera_link", "optical", 5, cam_from_opt, true).unwrap();
        b.insert("base_link", "tool0", 5, base_from_tool, true).unwrap();
        let p = Point3::new(0.1, -0.3, 0.9);
        let got = b.lookup("base_link", "optical", 123).unwrap() * p;
        let want = base_from_cam * (cam_from_opt * p);
        assert!((got - want).norm() < 1e-12, "{got} vs {want}");
        // Sideways through base_link: tool0_from_optical.
        let got = b.lookup("tool0", "optical", 0).unwrap() * p;
        let want = base_from_tool.inverse() * (base_from_cam * (cam_from_opt * p));
        assert!((got - want).norm() < 1e-12);
        // And the inverse direction.
        let round = b.lookup("optical", "base_link", 0).unwrap()
            * (b.lookup("base_link", "optical", 0).unwrap() * p);
        assert!((round - p).norm() < 1e-12);
    }

    #[test]
    fn interpolates_dynamic_transforms_and_refuses_to_extrapolate() {
        let mut b = TfBuffer::new(10.0);
        let s = 1_000_000_000i64;
        b.insert("base_link", "cam", 10 * s, iso([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 0.0), false)
            .unwrap();
        b.insert("base_link", "cam", 12 * s, iso([2.0, 0.0, 0.0], [0.0, 0.0, 1.0], 1.0), false)
            .unwrap();
        let mid = b.lookup("base_link", "cam", 11 * s).unwrap();
        assert!((mid.translation.vector.x - 1.0).abs() < 1e-12);
        assert!((mid.rotation.angle() - 0.5).abs() < 1e-12, "slerp halfway");
        let e = b.lookup("base_link", "cam", 13 * s).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("'cam' to 'base_link'") && text.contains("10.000 ..= 12.000"),
            "{text}"
        );
        assert!(e.awaits_newer_transform());
        let past = b.lookup("base_link", "cam", 9 * s).unwrap_err();
        assert!(!past.awaits_newer_transform());
        assert!((b.lookup("base_link", "cam", LATEST).unwrap().translation.x - 2.0).abs() < 1e-12);
        // Out-of-order arrival is sorted in.
        b.insert("base_link", "cam", 11 * s, iso([5.0, 0.0, 0.0], [0.0, 0.0, 1.0], 0.0), false)
            .unwrap();
        assert!((b.lookup("base_link", "cam", 11 * s).unwrap().translation.x - 5.0).abs() < 1e-12);
    }

    #[test]
    fn history_is_bounded_by_time_and_count() {
        let mut b = TfBuffer::new(1.0);
        let ms = 1_000_000i64;
        for k in 0..3000 {
            b.insert("a", "b", 1 + k * ms, Isometry3::identity(), false).unwrap();
        }
        // Only the last second (plus the sample at its edge) remains.
        let e = b.lookup("a", "b", 1 + 1000 * ms).unwrap_err();
        assert!(matches!(e, TfError::Extrapolation { .. }), "{e}");
        assert!(b.lookup("a", "b", 1 + 2500 * ms).is_ok());
        let mut flood = TfBuffer::new(1e9);
        for k in 0..(MAX_SAMPLES_PER_EDGE as i64 + 50) {
            flood.insert("a", "b", 1 + k, Isometry3::identity(), false).unwrap();
        }
        let Samples::Dynamic(s) = &flood.edges["b"].samples else { panic!() };
        assert_eq!(s.len(), MAX_SAMPLES_PER_EDGE);
        assert_eq!(TfBuffer::new(f64::INFINITY).history_s(), f64::INFINITY);
    }

    #[test]
    fn unknown_disconnected_loops_and_bad_values_are_named() {
        let mut b = TfBuffer::new(10.0);
        b.insert("base_link", "cam", 0, Isometry3::identity(), true).unwrap();
        b.insert("world", "table", 0, Isometry3::identity(), true).unwrap();
        let e = b.lookup("base_link", "nowhere", 0).unwrap_err().to_string();
        assert!(
            e.contains("from 'nowhere' to 'base_link'") && e.contains("frame 'nowhere' has never"),
            "{e}"
        );
        let e = b.lookup("base_link", "table", 0).unwrap_err().to_string();
        assert!(e.contains("'table' to 'base_link'") && e.contains("'world'"), "{e}");
        assert!(b.insert("cam", "base_link", 0, Isometry3::identity(), true).is_err(), "loop");
        assert!(b.insert("x", "x", 0, Isometry3::identity(), true).is_err());
        let mut nan = Isometry3::identity();
        nan.translation.vector.x = f64::NAN;
        assert!(b.insert("base_link", "y", 0, nan, true).is_err());
        assert_eq!(b.frames(), vec!["base_link", "cam", "table", "world"]);
        // A new parent replaces the old edge (tf2 does the same).
        b.insert("world", "cam", 0, Isometry3::identity(), true).unwrap();
        assert!(b.lookup("base_link", "cam", 0).is_err());
        assert!(b.lookup("table", "cam", 0).is_ok());
    }
}
