//! Offline evaluation of a replay: each predicted keyframe against the demonstrated next one.
//!
//! The demonstrated answer to the observation an action was computed from (the cloud stamped
//! `action.header.stamp`):
//! - **expert**: the `/expert/keyframe` message with the same header stamp (the recorder stamps
//!   the expert's command with the cloud it answers), when the bag has one: pose, gripper and
//!   collision flag as the expert commanded them;
//! - **joints** otherwise: the first demonstration keyframe ([`crate::logic::data::keyframes`], the
//!   same heuristic as `extract`) after the cloud whose TCP pose differs from the TCP at the
//!   cloud (more than 5 mm or 2°) or whose gripper state differs — the next place the arm went.
//!   Its gripper state is the opening at that frame; no collision flag is known.
//!
//! Translation error in cm, rotation error in degrees (the angle of the relative rotation),
//! gripper and collision-flag agreement, and the latency split of each action.

use serde::Serialize;

use crate::adapters::extract::ExtractOptions;
use crate::logic::data::keyframes::find_keyframes;
use crate::logic::node::params::NodeParams;

use super::driver::{Latency, ReplayRun};

/// Where the demonstrated keyframe came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetSource {
    Expert,
    Joints,
}

/// One action and its comparison with the demonstration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ActionRow {
    pub sequence: u64,
    pub episode_id: u32,
    pub keyframe_index: u32,
    /// Bag time (s from the first message) of the observation cloud and of the decision.
    pub cloud_t_s: f64,
    pub decided_t_s: f64,
    pub position: [f64; 3],
    pub orientation_xyzw: [f64; 4],
    pub gripper_open: bool,
    pub collision_avoidance: bool,
    pub confidence: f32,
    pub target: Option<TargetSource>,
    /// Index of the expert keyframe or of the joint-state keyframe compared with.
    pub target_index: Option<usize>,
    pub target_position: Option<[f64; 3]>,
    pub translation_error_cm: Option<f64>,
    pub rotation_error_deg: Option<f64>,
    pub gripper_correct: Option<bool>,
    pub collision_correct: Option<bool>,
    pub latency: Latency,
}

/// Mean, median and max of a set of values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stats {
    pub n: usize,
    pub mean: f64,
    pub median: f64,
    pub p90: f64,
    pub max: f64,
}

impl Stats {
    /// None for an empty set.
    pub fn of(values: &[f64]) -> Option<Stats> {
        if values.is_empty() {
            return None;
        }
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        Some(Stats {
            n: v.len(),
            mean: v.iter().sum::<f64>() / v.len() as f64,
            median: q(0.5),
            p90: q(0.9),
            max: v[v.len() - 1],
        })
    }
}

/// The whole report (`--json` prints it as is).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayReport {
    pub bag: String,
    pub policy: String,
    pub out_bag: Option<String>,
    pub messages: u64,
    pub bytes_read: u64,
    pub bag_seconds: f64,
    pub wall_seconds: f64,
    /// Bag seconds replayed per wall second.
    pub speed: f64,
    pub actions: usize,
    pub statuses: u64,
    pub rejections: Vec<String>,
    pub skipped_messages: Vec<String>,
    pub faults: Vec<String>,
    pub demo_keyframes: usize,
    pub expert_keyframes: usize,
    pub compared: usize,
    pub translation_error_cm: Option<Stats>,
    pub rotation_error_deg: Option<Stats>,
    pub gripper_accuracy: Option<f64>,
    pub collision_accuracy: Option<f64>,
    pub latency_total_ms: Option<Stats>,
    pub latency_encode_ms: Option<Stats>,
    pub latency_sample_ms: Option<Stats>,
    pub latency_safety_ms: Option<Stats>,
    pub rows: Vec<ActionRow>,
}

fn rotation_deg(a: [f64; 4], b: [f64; 4]) -> f64 {
    let na = a.iter().map(|x| x * x).sum::<f64>().sqrt();
    let nb = b.iter().map(|x| x * x).sum::<f64>().sqrt();
    let dot = (a.iter().zip(b.iter()).map(|(x, y)| x * y).sum::<f64>() / (na * nb)).abs().min(1.0);
    2.0 * dot.acos().to_degrees()
}

fn quat_xyzw(r: &nalgebra::UnitQuaternion<f64>) -> [f64; 4] {
    [r.i, r.j, r.k, r.w]
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// A demonstration target an action is compared with: (source, index, position,
/// orientation xyzw, gripper_open, collision flag if the source has one).
type DemoTarget = (TargetSource, usize, [f64; 3], [f64; 4], bool, Option<bool>);

/// Compares a replay's actions with the demonstration in its bag.
pub fn evaluate(
    run: &ReplayRun,
    params: &NodeParams,
) -> Result<ReplayReport, crate::core::kinematics::arm::ArmModelError> {
    let kin = params.arm_model()?;
    let kcfg = ExtractOptions::from_params(params).keyframes;
    let kf = find_keyframes(&run.frames, &kcfg).keyframes;
    let tcp = |i: usize| {
        let iso = kin.tcp_in_base_link(&run.frames[i].q);
        let t = iso.translation.vector;
        ([t.x, t.y, t.z], quat_xyzw(&iso.rotation))
    };
    let t_s = |ns: i64| (ns - run.first_ns) as f64 * 1e-9;
    let mut rows = Vec::with_capacity(run.actions.len());
    for a in &run.actions {
        let act = &a.action;
        let c_ns = act.header.stamp.to_nanos();
        let p = &act.pose;
        let position = [p.position.x, p.position.y, p.position.z];
        let orientation = [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w];
        let mut target: Option<DemoTarget> = None;
        if let Some((j, (_, e))) =
            run.experts.iter().enumerate().find(|(_, (_, e))| e.header.stamp.to_nanos() == c_ns)
        {
            let ep = &e.pose;
            target = Some((
                TargetSource::Expert,
                j,
                [ep.position.x, ep.position.y, ep.position.z],
                [ep.orientation.x, ep.orientation.y, ep.orientation.z, ep.orientation.w],
                e.gripper_open,
                Some(e.collision_avoidance),
            ));
        } else if !run.frames.is_empty() {
            let now = run.frames.partition_point(|f| f.t_ns <= c_ns).saturating_sub(1);
            let (p0, q0) = tcp(now);
            let open0 = run.frames[now].gripper_open >= kcfg.gripper_threshold;
            for (k, key) in kf.iter().enumerate().filter(|(_, k)| k.t_ns > c_ns) {
                let (pk, qk) = tcp(key.frame);
                let openk = run.frames[key.frame].gripper_open >= kcfg.gripper_threshold;
                if dist(pk, p0) > 0.005 || rotation_deg(qk, q0) > 2.0 || openk != open0 {
                    target = Some((TargetSource::Joints, k, pk, qk, openk, None));
                    break;
                }
            }
        }
        rows.push(ActionRow {
            sequence: act.sequence,
            episode_id: act.episode_id,
            keyframe_index: act.keyframe_index,
            cloud_t_s: t_s(c_ns),
            decided_t_s: t_s(a.decided_ns),
            position,
            orientation_xyzw: orientation,
            gripper_open: act.gripper_open,
            collision_avoidance: act.collision_avoidance,
            confidence: act.confidence,
            target: target.map(|t| t.0),
            target_index: target.map(|t| t.1),
            target_position: target.map(|t| t.2),
            translation_error_cm: target.map(|t| dist(position, t.2) * 100.0),
            rotation_error_deg: target.map(|t| rotation_deg(orientation, t.3)),
            gripper_correct: target.map(|t| t.4 == act.gripper_open),
            collision_correct: target.and_then(|t| t.5.map(|c| c == act.collision_avoidance)),
            latency: a.latency,
        });
    }
    let vals =
        |f: &dyn Fn(&ActionRow) -> Option<f64>| rows.iter().filter_map(f).collect::<Vec<f64>>();
    let acc = |f: &dyn Fn(&ActionRow) -> Option<bool>| {
        let v: Vec<bool> = rows.iter().filter_map(f).collect();
        (!v.is_empty()).then(|| v.iter().filter(|x| **x).count() as f64 / v.len() as f64)
    };
    Ok(ReplayReport {
        bag: run.bag.display().to_string(),
        policy: run.policy.clone(),
        out_bag: run.out_bag.as_ref().map(|p| p.display().to_string()),
        messages: run.messages,
        bytes_read: run.bytes,
        bag_seconds: run.bag_seconds,
        wall_seconds: run.wall_seconds,
        speed: if run.wall_seconds > 0.0 { run.bag_seconds / run.wall_seconds } else { 0.0 },
        actions: run.actions.len(),
        statuses: run.statuses,
        rejections: run.rejections.iter().map(|(t, r)| format!("{:.3} s: {r}", t_s(*t))).collect(),
        skipped_messages: run.skipped.clone(),
        faults: run.faults.clone(),
        demo_keyframes: kf.len(),
        expert_keyframes: run.experts.len(),
        compared: rows.iter().filter(|r| r.target.is_some()).count(),
        translation_error_cm: Stats::of(&vals(&|r| r.translation_error_cm)),
        rotation_error_deg: Stats::of(&vals(&|r| r.rotation_error_deg)),
        gripper_accuracy: acc(&|r| r.gripper_correct),
        collision_accuracy: acc(&|r| r.collision_correct),
        latency_total_ms: Stats::of(&vals(&|r| Some(r.latency.total_ms as f64))),
        latency_encode_ms: Stats::of(&vals(&|r| Some(r.latency.encode_ms as f64))),
        latency_sample_ms: Stats::of(&vals(&|r| Some(r.latency.sample_ms as f64))),
        latency_safety_ms: Stats::of(&vals(&|r| Some(r.latency.safety_ms as f64))),
        rows,
    })
}

impl ReplayReport {
    /// The human-readable table: one row per action, then the summary.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let opt = |v: Option<f64>, prec: usize| {
            v.map_or_else(|| "-".to_string(), |x| format!("{x:.prec$}"))
        };
        let yn = |v: Option<bool>| v.map_or("-", |b| if b { "yes" } else { "NO" });
        let _ = writeln!(s, "replay of {} with {}", self.bag, self.policy);
        let _ = writeln!(
            s,
            "{:>4} {:>3} {:>3} {:>8} {:>26} {:>7} {:>7} {:>8} {:>8} {:>7} {:>7} {:>9}",
            "seq",
            "ep",
            "kf",
            "cloud_s",
            "position (m)",
            "gripper",
            "target",
            "err_cm",
            "err_deg",
            "grip_ok",
            "coll_ok",
            "total_ms"
        );
        for r in &self.rows {
            let target = match (r.target, r.target_index) {
                (Some(TargetSource::Expert), Some(i)) => format!("exp{i}"),
                (Some(TargetSource::Joints), Some(i)) => format!("kf{i}"),
                _ => "-".into(),
            };
            let pos = format!("({:.3}, {:.3}, {:.3})", r.position[0], r.position[1], r.position[2]);
            let _ = writeln!(
                s,
                "{:>4} {:>3} {:>3} {:>8.3} {:>26} {:>7} {:>7} {:>8} {:>8} {:>7} {:>7} {:>9.1}",
                r.sequence,
                r.episode_id,
                r.keyframe_index,
                r.cloud_t_s,
                pos,
                if r.gripper_open { "open" } else { "closed" },
                target,
                opt(r.translation_error_cm, 2),
                opt(r.rotation_error_deg, 1),
                yn(r.gripper_correct),
                yn(r.collision_correct),
                r.latency.total_ms
            );
        }
        let st = |x: &Option<Stats>, unit: &str| {
            x.map_or_else(
                || "-".into(),
                |x| {
                    format!(
                        "mean {:.2} {unit}, median {:.2}, p90 {:.2}, max {:.2} (n {})",
                        x.mean, x.median, x.p90, x.max, x.n
                    )
                },
            )
        };
        let pct = |x: Option<f64>| x.map_or_else(|| "-".into(), |x| format!("{:.0}%", x * 100.0));
        let _ = writeln!(s, "actions: {} ({} compared with the demonstration; {} demo keyframes, {} expert keyframes)", self.actions, self.compared, self.demo_keyframes, self.expert_keyframes);
        let _ = writeln!(s, "translation error: {}", st(&self.translation_error_cm, "cm"));
        let _ = writeln!(s, "rotation error: {}", st(&self.rotation_error_deg, "deg"));
        let _ = writeln!(
            s,
            "gripper accuracy: {}, collision-flag accuracy: {}",
            pct(self.gripper_accuracy),
            pct(self.collision_accuracy)
        );
        let _ = writeln!(s, "latency total: {}", st(&self.latency_total_ms, "ms"));
        let _ = writeln!(
            s,
            "latency encode: {}; sample: {}; safety: {}",
            st(&self.latency_encode_ms, "ms"),
            st(&self.latency_sample_ms, "ms"),
            st(&self.latency_safety_ms, "ms")
        );
        let _ = writeln!(
            s,
            "replayed {:.2} s of bag in {:.2} s wall ({:.2}x), {} messages, {:.1} MB; {} statuses, {} rejections, {} skipped messages",
            self.bag_seconds, self.wall_seconds, self.speed, self.messages, self.bytes_read as f64 / 1e6, self.statuses, self.rejections.len(), self.skipped_messages.len()
        );
        for f in &self.faults {
            let _ = writeln!(s, "BAG FAULT: {f}");
        }
        if let Some(o) = &self.out_bag {
            let _ = writeln!(s, "output bag: {o}");
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_and_rotation_error() {
        let s = Stats::of(&[3.0, 1.0, 2.0]).unwrap();
        assert_eq!((s.n, s.mean, s.median, s.max), (3, 2.0, 2.0, 3.0));
        assert!(Stats::of(&[]).is_none());
        let id = [0.0, 0.0, 0.0, 1.0];
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((rotation_deg(id, [0.0, 0.0, h, h]) - 90.0).abs() < 1e-9);
        assert!(
            rotation_deg(id, [0.0, 0.0, 0.0, -1.0]).abs() < 1e-6,
            "q and -q are the same rotation"
        );
    }
}
