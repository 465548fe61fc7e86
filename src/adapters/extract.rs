//! `pdfactor extract`: rosbag2 demonstrations → keyframe training samples as safetensors shards.
//!
//! Each bag is one episode. Its joint states give the keyframes ([`crate::logic::data::keyframes`]); the
//! episode's samples are `(observation at o_k) → (state at keyframe k)` for every keyframe k,
//! where `o_0` is the episode origin (the robot at rest before it first moves) and
//! `o_k = keyframe k-1`, so n keyframes give n samples and the last keyframe is only a target.
//! The observation is the latest `/points` cloud logged at or before `o_k` (else the
//! bag's first; decoded, reduced (`cloud.max_width`, `cloud.voxel_m`) and moved into
//! base_frame by the node's `cloud_in_frame`, cropped to the scene bounds), the latest
//! instruction at or before it (else the bag's first), proprioception from the node's forward kinematics of the joints at
//! `o_k` plus the gripper opening, and the node's text encoder's token features. The target is
//! the TCP pose at keyframe k (forward kinematics), its gripper state (opening ≥ 0.5) and the
//! collision-avoidance flag: the expert's flag from `/expert/keyframe` when that topic is in the
//! bag and the keyframe matched an expert keyframe, **false otherwise** (bags recorded without
//! an expert carry no flag).
//!
//! # Matching against the expert (report only)
//! Expert keyframe j is logged when the expert commands it; it is *done* when the expert
//! commands keyframe j+1 (the recorder holds the robot at rest until then), or at the bag's last
//! joint state for the last one. A found keyframe matches expert keyframe j when its time is
//! within one joint-state period (the median, + 1 ms) of that reference time; each is used once.
//!
//! # Shard layout (`shard_NNNNN.safetensors`, little endian, S samples, P points, T tokens)
//!
//! | tensor | dtype | shape | meaning |
//! |---|---|---|---|
//! | `xyz` | F32 | `[P, 3]` | cropped cloud points of all samples, concatenated, metres in `base_frame` |
//! | `rgb` | U8 | `[P, 3]` | colours 0..=255 |
//! | `pixel` | I32 | `[P]` | organized clouds: pixel index `row * width + col` in the source image (the canvas); −1 for unorganized clouds |
//! | `cloud_offsets` | I64 | `[S + 1]` | sample i's points are rows `cloud_offsets[i] .. cloud_offsets[i+1]` |
//! | `grid_hw` | I32 | `[S, 2]` | source image `(height, width)` (height 1 for an unorganized cloud); with several cameras the canvas their images are stacked in |
//! | `grid_tiles` | I32 | `[S, T, 3]` | only with several cameras: each camera's image `(row0, height, width)` in the canvas, rows of height 0 padding samples with fewer |
//! | `lang` | F32 | `[T, lang_dim]` | language token features (incl. [CLS]/[SEP]), concatenated |
//! | `lang_offsets` | I64 | `[S + 1]` | sample i's tokens are rows `lang_offsets[i] .. lang_offsets[i+1]` |
//! | `proprio` | F32 | `[S, 10]` | `model::policy::proprio_vector`: `[t_norm (3), rot6d (6), gripper_open (1)]` |
//! | `target_action` | F32 | `[S, 9]` | next keyframe's TCP: translation normalised to [-1, 1] by the bounds + 6D rotation (`crate::core::pose`) |
//! | `target_position` | F32 | `[S, 3]` | the same translation in metres (for augmentation) |
//! | `target_gripper_open` | F32 | `[S]` | 1 = open |
//! | `target_collision` | F32 | `[S]` | 1 = collision avoidance (expert flag; 0 without an expert topic) |
//! | `episode` | I32 | `[S]` | episode index into `manifest.json` `episodes` |
//! | `keyframe` | I32 | `[S]` | index of the target keyframe in the episode (sample k: observation at origin/keyframe k-1) |
//! | `cloud_stamp_ns` | I64 | `[S]` | header stamp of the observation cloud |
//!
//! Shard metadata (`__metadata__`): `format = pdfactor-keyframes-v1`, `scene_min`, `scene_max`
//! (JSON arrays). `manifest.json` holds the parameters used, bounds, counts, the shard list and
//! the per-episode keyframe report.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::Instant;

use safetensors::tensor::{Dtype, TensorView};
use serde::Serialize;
use thiserror::Error;

use crate::adapters::bag::{Bag, BagError, RawMessage};
use crate::core::cloud::SceneBounds;
use crate::core::frames::TfBuffer;
use crate::core::kinematics::arm::ArmModel;
use crate::core::kinematics::arm::ArmModelError;
use crate::core::kinematics::ur::{arm_joints, UR_JOINT_NAMES};
use crate::core::model::pdfactor_policy::proprio_vector;
use crate::core::policy::Proprioception;
use crate::core::pose::rot6d_from_matrix;
use crate::core::text::LanguageEncoder;
use crate::logic::cloud_input::cloud_in_frame;
use crate::logic::data::keyframes::{
    find_keyframes, JointFrame, KeyframeConfig, KeyframeReason, Keyframes,
};
use crate::logic::node::params::{NodeParams, ParamError};
use crate::msgs::convert::insert_tf_message;
use crate::msgs::tf::{TfMessage, TOPIC_TF, TOPIC_TF_STATIC};
use crate::msgs::{JointState, KeyframeAction, PointCloud2, StringMsg};

/// Topic of the scripted expert's keyframes in sim recordings (`scripts/record_demos.py`).
pub const EXPERT_TOPIC: &str = "/expert/keyframe";
pub const FORMAT: &str = "pdfactor-keyframes-v1";

#[derive(Debug, Error)]
pub enum ExtractError {
    #[error(transparent)]
    Bag(#[from] BagError),
    #[error("{path}: {reason}")]
    Io { path: PathBuf, reason: String },
    #[error(
        "no rosbag2 bags under {0} (a bag is a directory with metadata.yaml, or a .mcap/.db3 file)"
    )]
    NoBags(PathBuf),
    #[error("parameters: {0}")]
    Params(#[from] ParamError),
    #[error(transparent)]
    Arm(#[from] ArmModelError),
    #[error("{bag}: {reason}")]
    Episode { bag: PathBuf, reason: String },
    #[error("writing {path}: {reason}")]
    Write { path: PathBuf, reason: String },
}

#[derive(Debug, Clone)]
pub struct ExtractOptions {
    pub samples_per_shard: usize,
    pub keyframes: KeyframeConfig,
    /// Recorded in the manifest.
    pub params_file: Option<PathBuf>,
    /// Where to draw one PNG per episode of joint speed with the keyframes marked
    /// (`extract --plot`, [`crate::logic::data::plot`]); `None`: no plots.
    pub plot_dir: Option<PathBuf>,
}

impl ExtractOptions {
    pub fn from_params(p: &NodeParams) -> Self {
        Self {
            samples_per_shard: 64,
            keyframes: KeyframeConfig {
                rest_velocity: p.rest_velocity,
                ..KeyframeConfig::default()
            },
            params_file: None,
            plot_dir: None,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct KeyframeReport {
    pub t_s: f64,
    pub reason: KeyframeReason,
    /// Index of the matched expert keyframe.
    pub expert: Option<usize>,
}

#[derive(Debug, Clone, Serialize, Default)]
pub struct EpisodeReport {
    pub bag: String,
    pub instruction: String,
    pub joint_states: usize,
    pub clouds: usize,
    pub origin_t_s: f64,
    pub keyframes: Vec<KeyframeReport>,
    /// None when the bag has no expert topic.
    pub expert_keyframes: Option<usize>,
    pub matched: usize,
    /// Mean distance (m) between the TCP at a matched keyframe and the expert's target pose.
    pub matched_position_error_m: Option<f64>,
    pub samples: usize,
    /// Why the episode was skipped (a bag fault, no instruction, …).
    pub error: Option<String>,
    /// The episode's keyframe plot, when `--plot` drew one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plot: Option<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ExtractReport {
    pub episodes: Vec<EpisodeReport>,
    pub samples: usize,
    pub shards: Vec<String>,
    pub expert_keyframes: usize,
    pub matched: usize,
    /// matched / expert_keyframes (None without expert topics).
    pub match_rate: Option<f64>,
    pub bytes_read: u64,
    pub seconds: f64,
}

impl ExtractReport {
    pub fn mb_per_s(&self) -> f64 {
        self.bytes_read as f64 / 1e6 / self.seconds.max(1e-9)
    }

    /// Human-readable per-episode table.
    pub fn table(&self) -> String {
        let mut s = String::from(
            "episode                          kf  expert  matched  samples  tcp-err\n",
        );
        for e in &self.episodes {
            if let Some(err) = &e.error {
                s.push_str(&format!("{:<32} SKIPPED: {err}\n", e.bag));
                continue;
            }
            let ex = e.expert_keyframes.map_or("-".to_string(), |n| n.to_string());
            let err = e
                .matched_position_error_m
                .map_or("-".to_string(), |m| format!("{:.1} mm", m * 1e3));
            s.push_str(&format!(
                "{:<32} {:>3} {:>7} {:>8} {:>8}  {err}\n",
                e.bag,
                e.keyframes.len(),
                ex,
                e.matched,
                e.samples
            ));
        }
        match self.match_rate {
            Some(r) => s.push_str(&format!(
                "expert keyframes matched: {}/{} = {:.1}% (rule: within one joint-state period of the expert's next command)\n",
                self.matched,
                self.expert_keyframes,
                r * 100.0
            )),
            None => s.push_str("no expert keyframe topic in these bags\n"),
        }
        s.push_str(&format!(
            "{} samples in {} shards; read {:.1} MB in {:.2} s ({:.0} MB/s)\n",
            self.samples,
            self.shards.len(),
            self.bytes_read as f64 / 1e6,
            self.seconds,
            self.mb_per_s()
        ));
        s
    }
}

/// The bags under `dir`: `dir` itself when it is a bag, else its entries that are bags (a
/// directory with metadata.yaml or with .mcap/.db3 files, or such a file), sorted.
pub fn find_bags(dir: &Path) -> Result<Vec<PathBuf>, ExtractError> {
    let is_bag_file = |p: &Path| {
        p.is_file() && matches!(p.extension().and_then(|e| e.to_str()), Some("mcap" | "db3"))
    };
    if dir.join("metadata.yaml").is_file() || is_bag_file(dir) {
        return Ok(vec![dir.to_path_buf()]);
    }
    let rd = std::fs::read_dir(dir)
        .map_err(|e| ExtractError::Io { path: dir.to_path_buf(), reason: e.to_string() })?;
    let mut out: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.join("metadata.yaml").is_file()
                || is_bag_file(p)
                || (p.is_dir()
                    && std::fs::read_dir(p)
                        .is_ok_and(|mut rd| rd.any(|e| e.is_ok_and(|e| is_bag_file(&e.path())))))
        })
        .collect();
    out.sort();
    if out.is_empty() {
        return Err(ExtractError::NoBags(dir.to_path_buf()));
    }
    Ok(out)
}

/// A demonstration frame from a joint state logged at `t_ns`: the six UR joints (by name; None
/// when the message lacks them), their velocities when given for every joint, and the gripper
/// opening (`prev`'s when this message has no usable gripper joint; open without a gripper).
pub fn joint_frame(
    s: &JointState,
    t_ns: i64,
    p: &NodeParams,
    prev: Option<&JointFrame>,
) -> Option<JointFrame> {
    let q = arm_joints(&s.name, &s.position).ok()?;
    let qd = if s.velocity.len() == s.name.len() {
        let mut v = [0.0; 6];
        let mut ok = true;
        for (j, want) in UR_JOINT_NAMES.iter().enumerate() {
            match s.name.iter().position(|n| n == want) {
                Some(k) => v[j] = s.velocity[k],
                None => ok = false,
            }
        }
        ok.then_some(v)
    } else {
        None
    };
    let gripper_open = if p.gripper_joint.is_empty() {
        1.0
    } else {
        match s.name.iter().position(|n| n == &p.gripper_joint).and_then(|k| s.position.get(k)) {
            Some(x) if x.is_finite() => p.gripper_opening(*x),
            _ => prev.map_or(1.0, |f| f.gripper_open),
        }
    };
    Some(JointFrame { t_ns, q, qd, gripper_open })
}

/// One training sample before it is packed into a shard.
struct Sample {
    xyz: Vec<[f32; 3]>,
    rgb: Vec<[u8; 3]>,
    pixel: Vec<i32>,
    grid_hw: [i32; 2],
    /// The cameras' images `(row0, height, width)` in the canvas (one for one camera).
    grid_tiles: Vec<[i32; 3]>,
    lang: Vec<f32>,
    lang_tokens: usize,
    proprio: [f32; 10],
    action: [f32; 9],
    position: [f32; 3],
    gripper_open: f32,
    collision: f32,
    episode: i32,
    keyframe: i32,
    stamp_ns: i64,
}

struct Ctx<'a> {
    params: &'a NodeParams,
    bounds: SceneBounds,
    kin: ArmModel,
    opts: &'a ExtractOptions,
}

fn ep_err(bag: &Path, reason: impl Into<String>) -> ExtractError {
    ExtractError::Episode { bag: bag.to_path_buf(), reason: reason.into() }
}

/// Latest index with `times[i] <= t` (else None).
fn latest_at_or_before(times: &[i64], t: i64) -> Option<usize> {
    let n = times.partition_point(|&x| x <= t);
    n.checked_sub(1)
}

fn episode(
    ctx: &Ctx<'_>,
    bag_path: &Path,
    episode_index: usize,
    encoder: &mut dyn LanguageEncoder,
    report: &mut EpisodeReport,
    bytes: &mut u64,
) -> Result<Vec<Sample>, ExtractError> {
    let p = ctx.params;
    let bag = Bag::open(bag_path)?;
    for topic in &p.cloud_topics {
        bag.check_type::<PointCloud2>(topic)?;
    }
    bag.check_type::<JointState>(&p.topic_joint_states)?;
    bag.check_type::<StringMsg>(&p.topic_instruction)?;
    let has_expert = bag.check_type::<KeyframeAction>(EXPERT_TOPIC)?;
    bag.check_type::<TfMessage>(TOPIC_TF)?;
    bag.check_type::<TfMessage>(TOPIC_TF_STATIC)?;
    let mut topics: Vec<&str> = p.cloud_topics.iter().map(String::as_str).collect();
    topics.extend([
        p.topic_joint_states.as_str(),
        p.topic_instruction.as_str(),
        EXPERT_TOPIC,
        TOPIC_TF,
        TOPIC_TF_STATIC,
    ]);
    let read = bag.read(Some(&topics));
    *bytes += read.bytes;
    let msgs = read.into_result()?;

    let mut transforms = TfBuffer::new(f64::INFINITY);
    let (mut js, mut instr, mut expert): (Vec<&RawMessage>, Vec<&RawMessage>, Vec<&RawMessage>) =
        Default::default();
    // Each camera's clouds, in the order of topics.points.
    let mut clouds: Vec<Vec<&RawMessage>> = vec![Vec::new(); p.cloud_topics.len()];
    for m in &msgs {
        if m.topic == p.topic_joint_states {
            js.push(m);
        } else if let Some(k) = p.cloud_topics.iter().position(|t| *t == m.topic) {
            clouds[k].push(m);
        } else if m.topic == p.topic_instruction {
            instr.push(m);
        } else if m.topic == EXPERT_TOPIC {
            expert.push(m);
        } else if m.topic == TOPIC_TF || m.topic == TOPIC_TF_STATIC {
            // Offline the whole recording is at hand: every transform, however old, is kept.
            let tf: TfMessage = m.decode(&bag)?;
            for e in insert_tf_message(&mut transforms, &tf, m.topic == TOPIC_TF_STATIC) {
                tracing::warn!("{}: {e}", m.topic);
            }
        }
    }
    // Joint states → frames (messages without the arm joints, e.g. a gripper driver's own, are skipped).
    let mut frames: Vec<JointFrame> = Vec::with_capacity(js.len());
    for m in &js {
        let s: JointState = m.decode(&bag)?;
        if let Some(f) = joint_frame(&s, m.log_time_ns, p, frames.last()) {
            frames.push(f);
        }
    }
    report.joint_states = frames.len();
    report.clouds = clouds.iter().map(Vec::len).sum();
    if frames.len() < 2 {
        return Err(ep_err(
            bag_path,
            format!("{} usable joint states on {}", frames.len(), p.topic_joint_states),
        ));
    }
    if let Some(k) = clouds.iter().position(Vec::is_empty) {
        return Err(ep_err(bag_path, format!("no clouds on {}", p.cloud_topics[k])));
    }
    let instructions: Vec<(i64, String)> = instr
        .iter()
        .map(|m| m.decode::<StringMsg>(&bag).map(|s| (m.log_time_ns, s.data)))
        .collect::<Result<Vec<_>, _>>()?
        .into_iter()
        .filter(|(_, s)| !s.trim().is_empty())
        .collect();
    if instructions.is_empty() {
        return Err(ep_err(bag_path, format!("no instruction on {}", p.topic_instruction)));
    }
    let experts: Vec<(i64, KeyframeAction)> = expert
        .iter()
        .map(|m| m.decode::<KeyframeAction>(&bag).map(|k| (m.log_time_ns, k)))
        .collect::<Result<_, _>>()?;

    let Keyframes { origin, keyframes } = find_keyframes(&frames, &ctx.opts.keyframes);
    let t0 = frames[0].t_ns;
    report.origin_t_s = (frames[origin].t_ns - t0) as f64 * 1e-9;
    report.instruction = instructions[0].1.clone();

    // Match against the expert: expert keyframe j is reached when the expert sends its next
    // command (the last one: at the end of the bag).
    let last_t = frames[frames.len() - 1].t_ns;
    let expert_reached_t: Vec<i64> =
        (0..experts.len()).map(|j| experts.get(j + 1).map_or(last_t, |e| e.0)).collect();
    let mut matched_expert: Vec<Option<usize>> = vec![None; keyframes.len()];
    if has_expert {
        let tol =
            (crate::logic::data::keyframes::median_period_s(&frames) * 1e9) as i64 + 1_000_000;
        let mut used = vec![false; keyframes.len()];
        let mut err_sum = 0.0;
        for (j, &reference) in expert_reached_t.iter().enumerate() {
            let best = keyframes
                .iter()
                .enumerate()
                .filter(|(i, k)| !used[*i] && (k.t_ns - reference).abs() <= tol)
                .min_by_key(|(_, k)| (k.t_ns - reference).abs());
            if let Some((i, k)) = best {
                used[i] = true;
                matched_expert[i] = Some(j);
                let tcp = ctx.kin.tcp_in_base_link(&frames[k.frame].q).translation.vector;
                let e = &experts[j].1.pose.position;
                err_sum +=
                    ((tcp.x - e.x).powi(2) + (tcp.y - e.y).powi(2) + (tcp.z - e.z).powi(2)).sqrt();
                report.matched += 1;
            }
        }
        report.expert_keyframes = Some(experts.len());
        if report.matched > 0 {
            report.matched_position_error_m = Some(err_sum / report.matched as f64);
        }
    }
    if let Some(dir) = &ctx.opts.plot_dir {
        let name = report.bag.trim_end_matches(".mcap").trim_end_matches(".db3");
        let path = dir.join(format!(
            "{}.png",
            if name.is_empty() { format!("episode_{episode_index}") } else { name.to_string() }
        ));
        let plot = crate::logic::data::plot::EpisodePlot {
            frames: &frames,
            origin,
            keyframes: &keyframes,
            expert_t_ns: &expert_reached_t,
            rest_velocity: ctx.opts.keyframes.rest_velocity,
        };
        // A plot that cannot be written is not a reason to drop the episode's samples.
        match crate::logic::data::plot::write_episode_png(&plot, &path) {
            Ok(()) => report.plot = Some(path.display().to_string()),
            Err(e) => tracing::warn!("{e}"),
        }
    }
    report.keyframes = keyframes
        .iter()
        .zip(&matched_expert)
        .map(|(k, m)| KeyframeReport {
            t_s: (k.t_ns - t0) as f64 * 1e-9,
            reason: k.reason,
            expert: *m,
        })
        .collect();

    // Samples.
    let cloud_times: Vec<Vec<i64>> =
        clouds.iter().map(|c| c.iter().map(|m| m.log_time_ns).collect()).collect();
    let instr_times: Vec<i64> = instructions.iter().map(|x| x.0).collect();
    let mut decoded: HashMap<Vec<usize>, crate::core::cloud::PointCloud> = HashMap::new();
    let mut samples = Vec::with_capacity(keyframes.len());
    for (k, target) in keyframes.iter().enumerate() {
        let obs_frame = if k == 0 { origin } else { keyframes[k - 1].frame };
        let t_obs = frames[obs_frame].t_ns;
        // Each camera's latest cloud at the observation, fused as the node fuses them.
        let picks: Vec<usize> = cloud_times
            .iter()
            .map(|times| latest_at_or_before(times, t_obs).unwrap_or(0))
            .collect();
        if let std::collections::hash_map::Entry::Vacant(slot) = decoded.entry(picks.clone()) {
            let mut parts = Vec::with_capacity(picks.len());
            for (cam, &ci) in picks.iter().enumerate() {
                let raw = clouds[cam][ci];
                let msg: PointCloud2 = raw.decode(&bag)?;
                let cloud = cloud_in_frame(&msg, &p.base_frame, &transforms, &p.cloud_reduction())
                    .map_err(|e| ep_err(bag_path, format!("cloud at {}: {e}", raw.at)))?;
                parts.push(cloud);
            }
            let fused = crate::core::cloud::PointCloud::fuse(&parts)
                .map_err(|e| ep_err(bag_path, format!("clouds at {}: {e}", t_obs)))?;
            slot.insert(fused.crop(&ctx.bounds));
        }
        let cloud = &decoded[&picks];
        // The image the featurizer sees: the binned one when the cloud was binned.
        let (grid_hw, grid_tiles) = match &cloud.grid {
            Some(g) => (
                [g.height as i32, g.width as i32],
                g.tiles.iter().map(|t| [t.row0 as i32, t.height as i32, t.width as i32]).collect(),
            ),
            None => ([1, cloud.len() as i32], Vec::new()),
        };
        let ii = latest_at_or_before(&instr_times, t_obs).unwrap_or(0);
        let text = &instructions[ii].1;
        let lang = encoder
            .encode(text)
            .map_err(|e| ep_err(bag_path, format!("text encoder on '{text}': {e}")))?;
        let of = &frames[obs_frame];
        let proprio = proprio_vector(
            &ctx.bounds,
            &Proprioception {
                tcp_in_base: ctx.kin.tcp_in_base_link(&of.q),
                gripper_open: of.gripper_open,
            },
        );
        let tf = &frames[target.frame];
        let tcp = ctx.kin.tcp_in_base_link(&tf.q);
        let t = tcp.translation.vector;
        let position = [t.x as f32, t.y as f32, t.z as f32];
        let tn = ctx.bounds.normalize(position);
        let r6 = rot6d_from_matrix(tcp.rotation.to_rotation_matrix().matrix());
        let mut action = [0.0f32; 9];
        action[..3].copy_from_slice(&tn);
        for i in 0..6 {
            action[3 + i] = r6[i] as f32;
        }
        let collision = matched_expert[k].is_some_and(|j| experts[j].1.collision_avoidance);
        let pixel = match &cloud.grid {
            Some(g) => g.pixel.iter().map(|&x| x as i32).collect(),
            None => vec![-1; cloud.len()],
        };
        samples.push(Sample {
            xyz: cloud.xyz.clone(),
            rgb: cloud.rgb.clone(),
            pixel,
            grid_hw,
            grid_tiles,
            lang: lang.data,
            lang_tokens: lang.n_tokens,
            proprio,
            action,
            position,
            gripper_open: if tf.gripper_open >= ctx.opts.keyframes.gripper_threshold {
                1.0
            } else {
                0.0
            },
            collision: if collision { 1.0 } else { 0.0 },
            episode: episode_index as i32,
            keyframe: k as i32,
            stamp_ns: cloud.stamp_ns,
        });
    }
    report.samples = samples.len();
    Ok(samples)
}

fn le<T: Copy, const N: usize>(
    v: impl IntoIterator<Item = T>,
    f: impl Fn(T) -> [u8; N],
) -> Vec<u8> {
    v.into_iter().flat_map(f).collect()
}

fn write_shard(
    path: &Path,
    samples: &[Sample],
    lang_dim: usize,
    bounds: &SceneBounds,
) -> Result<(), ExtractError> {
    let s = samples.len();
    let p: usize = samples.iter().map(|x| x.xyz.len()).sum();
    let t: usize = samples.iter().map(|x| x.lang_tokens).sum();
    let mut cloud_off = vec![0i64];
    let mut lang_off = vec![0i64];
    for x in samples {
        cloud_off.push(cloud_off[cloud_off.len() - 1] + x.xyz.len() as i64);
        lang_off.push(lang_off[lang_off.len() - 1] + x.lang_tokens as i64);
    }
    let mut tensors: BTreeMap<&str, (Dtype, Vec<usize>, Vec<u8>)> = BTreeMap::new();
    let f32le = |x: f32| x.to_le_bytes();
    tensors.insert(
        "xyz",
        (
            Dtype::F32,
            vec![p, 3],
            le(samples.iter().flat_map(|x| x.xyz.iter().flatten().copied()), f32le),
        ),
    );
    tensors.insert(
        "rgb",
        (
            Dtype::U8,
            vec![p, 3],
            samples.iter().flat_map(|x| x.rgb.iter().flatten().copied()).collect(),
        ),
    );
    tensors.insert(
        "pixel",
        (
            Dtype::I32,
            vec![p],
            le(samples.iter().flat_map(|x| x.pixel.iter().copied()), i32::to_le_bytes),
        ),
    );
    tensors.insert("cloud_offsets", (Dtype::I64, vec![s + 1], le(cloud_off, i64::to_le_bytes)));
    tensors.insert(
        "grid_hw",
        (Dtype::I32, vec![s, 2], le(samples.iter().flat_map(|x| x.grid_hw), i32::to_le_bytes)),
    );
    // Several cameras: their tiles per sample, rows of height 0 padding samples with fewer.
    let n_tiles = samples.iter().map(|x| x.grid_tiles.len()).max().unwrap_or(0);
    if n_tiles > 1 {
        let rows = samples.iter().flat_map(|x| {
            let pad = std::iter::repeat_n([0i32; 3], n_tiles - x.grid_tiles.len());
            x.grid_tiles.iter().copied().chain(pad).flatten()
        });
        tensors.insert("grid_tiles", (Dtype::I32, vec![s, n_tiles, 3], le(rows, i32::to_le_bytes)));
    }
    tensors.insert(
        "lang",
        (
            Dtype::F32,
            vec![t, lang_dim],
            le(samples.iter().flat_map(|x| x.lang.iter().copied()), f32le),
        ),
    );
    tensors.insert("lang_offsets", (Dtype::I64, vec![s + 1], le(lang_off, i64::to_le_bytes)));
    tensors.insert(
        "proprio",
        (Dtype::F32, vec![s, 10], le(samples.iter().flat_map(|x| x.proprio), f32le)),
    );
    tensors.insert(
        "target_action",
        (Dtype::F32, vec![s, 9], le(samples.iter().flat_map(|x| x.action), f32le)),
    );
    tensors.insert(
        "target_position",
        (Dtype::F32, vec![s, 3], le(samples.iter().flat_map(|x| x.position), f32le)),
    );
    tensors.insert(
        "target_gripper_open",
        (Dtype::F32, vec![s], le(samples.iter().map(|x| x.gripper_open), f32le)),
    );
    tensors.insert(
        "target_collision",
        (Dtype::F32, vec![s], le(samples.iter().map(|x| x.collision), f32le)),
    );
    tensors.insert(
        "episode",
        (Dtype::I32, vec![s], le(samples.iter().map(|x| x.episode), i32::to_le_bytes)),
    );
    tensors.insert(
        "keyframe",
        (Dtype::I32, vec![s], le(samples.iter().map(|x| x.keyframe), i32::to_le_bytes)),
    );
    tensors.insert(
        "cloud_stamp_ns",
        (Dtype::I64, vec![s], le(samples.iter().map(|x| x.stamp_ns), i64::to_le_bytes)),
    );
    let werr = |reason: String| ExtractError::Write { path: path.to_path_buf(), reason };
    let views = tensors
        .iter()
        .map(|(n, (dt, shape, b))| {
            TensorView::new(*dt, shape.clone(), b)
                .map(|v| (n.to_string(), v))
                .map_err(|e| werr(format!("{n}: {e}")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let meta = HashMap::from([
        ("format".to_string(), FORMAT.to_string()),
        ("scene_min".to_string(), format!("{:?}", bounds.min)),
        ("scene_max".to_string(), format!("{:?}", bounds.max)),
    ]);
    safetensors::serialize_to_file(views, Some(meta), path).map_err(|e| werr(e.to_string()))
}

/// Extracts every bag under `bags` into `out` (shards + `manifest.json`). Bad bags are skipped
/// and reported (their `error`), never fatal; no bag at all is an error.
pub fn extract(
    bags: &Path,
    params: &NodeParams,
    out: &Path,
    opts: &ExtractOptions,
    encoder: &mut dyn LanguageEncoder,
) -> Result<ExtractReport, ExtractError> {
    let start = Instant::now();
    let bounds = params.scene_bounds()?;
    let ctx = Ctx { params, bounds, kin: params.arm_model()?, opts };
    let list = find_bags(bags)?;
    for dir in std::iter::once(out).chain(opts.plot_dir.as_deref()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| ExtractError::Io { path: dir.to_path_buf(), reason: e.to_string() })?;
    }
    let per_shard = opts.samples_per_shard.max(1);
    let mut episodes = Vec::new();
    let mut pending: Vec<Sample> = Vec::new();
    let mut shards: Vec<(String, usize)> = Vec::new();
    let mut bytes = 0u64;
    let mut total = 0usize;
    let flush = |pending: &mut Vec<Sample>,
                 shards: &mut Vec<(String, usize)>,
                 all: bool|
     -> Result<(), ExtractError> {
        while pending.len() >= per_shard || (all && !pending.is_empty()) {
            let n = pending.len().min(per_shard);
            let chunk: Vec<Sample> = pending.drain(..n).collect();
            let name = format!("shard_{:05}.safetensors", shards.len());
            write_shard(&out.join(&name), &chunk, encoder_dim_of(&chunk), &bounds)?;
            shards.push((name, n));
        }
        Ok(())
    };
    for (i, b) in list.iter().enumerate() {
        let name = b
            .file_name()
            .map_or_else(|| b.display().to_string(), |n| n.to_string_lossy().into_owned());
        let mut rep = EpisodeReport { bag: name, ..EpisodeReport::default() };
        match episode(&ctx, b, i, encoder, &mut rep, &mut bytes) {
            Ok(samples) => {
                total += samples.len();
                pending.extend(samples);
                flush(&mut pending, &mut shards, false)?;
            }
            Err(e) => {
                rep.error = Some(e.to_string());
                rep.samples = 0;
            }
        }
        episodes.push(rep);
    }
    flush(&mut pending, &mut shards, true)?;
    let expert_keyframes: usize =
        episodes.iter().filter(|e| e.error.is_none()).filter_map(|e| e.expert_keyframes).sum();
    let matched: usize = episodes.iter().filter(|e| e.error.is_none()).map(|e| e.matched).sum();
    let any_expert = episodes.iter().any(|e| e.expert_keyframes.is_some());
    let report = ExtractReport {
        samples: total,
        shards: shards.iter().map(|s| s.0.clone()).collect(),
        expert_keyframes,
        matched,
        match_rate: (any_expert && expert_keyframes > 0)
            .then(|| matched as f64 / expert_keyframes as f64),
        bytes_read: bytes,
        seconds: start.elapsed().as_secs_f64(),
        episodes,
    };
    let manifest = serde_json::json!({
        "format": FORMAT,
        "params_file": opts.params_file.as_ref().map(|p| p.display().to_string()),
        "params": {
            "base_frame": params.base_frame,
            "topics": { "points": params.cloud_topics, "joint_states": params.topic_joint_states,
                        "instruction": params.topic_instruction, "expert_keyframe": EXPERT_TOPIC },
            "robot_model": params.robot_model,
            "tcp_offset_z": params.tcp_offset_z,
            "gripper_joint": params.gripper_joint,
            "gripper_open_position": params.gripper_open_position,
            "gripper_closed_position": params.gripper_closed_position,
            "cloud": { "max_width": params.cloud_max_width, "voxel_m": params.cloud_voxel_m },
        },
        "bounds": { "min": bounds.min, "max": bounds.max },
        "keyframe_config": {
            "rest_velocity": opts.keyframes.rest_velocity, "rest_min_s": opts.keyframes.rest_min_s,
            "motion_min_s": opts.keyframes.motion_min_s, "gripper_threshold": opts.keyframes.gripper_threshold,
        },
        "text_encoder": encoder.describe(),
        "lang_dim": encoder.dim(),
        "proprio_dim": 10,
        "action_dim": 9,
        "samples": report.samples,
        "shards": shards.iter().map(|(n, c)| serde_json::json!({"file": n, "samples": c})).collect::<Vec<_>>(),
        "match_rule": "a found keyframe matches expert keyframe j when within one joint-state period (+1 ms) of the expert's command of keyframe j+1 (last: the bag's last joint state)",
        "expert_keyframes": report.expert_keyframes,
        "matched": report.matched,
        "match_rate": report.match_rate,
        "episodes": report.episodes,
    });
    let mpath = out.join("manifest.json");
    let text = serde_json::to_string_pretty(&manifest)
        .map_err(|e| ExtractError::Write { path: mpath.clone(), reason: e.to_string() })?;
    std::fs::write(&mpath, text)
        .map_err(|e| ExtractError::Write { path: mpath.clone(), reason: e.to_string() })?;
    Ok(report)
}

fn encoder_dim_of(samples: &[Sample]) -> usize {
    samples.iter().find(|s| s.lang_tokens > 0).map_or(0, |s| s.lang.len() / s.lang_tokens)
}
