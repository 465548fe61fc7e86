//! [`PdfactorPolicy`]: the PDFactor network + few-step sampler as a [`Policy`].
//!
//! `act`: crop the cloud to the scene bounds, normalise, encode the instruction (the encoder
//! caches per string), run the encoder once, sample `candidates` actions in one batch (the
//! latent re-sampled at each candidate's translation every step), rank them by the density
//! of their translations, read the gripper/collision heads at each final translation, and
//! convert to metres and quaternions (`crate::core::pose`).
//!
//! With a second stage (PDFactor-2, [`PdfactorPolicy::with_fine_stage`]) the same observation is
//! then seen zoomed in on the first stage's choice (`super::zoom`), and a second network samples
//! the candidates again there: their translations come back to the base frame, their rotations
//! and gripper states are the second stage's, and they are ranked within the selection radius
//! divided by the zoom factor.

use std::path::Path;
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::core::cloud::SceneBounds;
use crate::core::diffusion::{
    rank_by_density, DdimSampler, EpsModel, SamplerConfig, SamplerWorkspace,
};
use crate::core::model::config::{ModelConfig, PROPRIO_DIM};
use crate::core::model::field::Field;
use crate::core::model::network::{
    DenoiserWorkspace, EncoderInput, EncoderWorkspace, Model, WeightsSource,
};
use crate::core::model::zoom::ZoomView;
use crate::core::model::ModelError;
use crate::core::policy::{
    ActionProposal, Candidate, InferenceTiming, Observation, Policy, PolicyError, PolicyInfo,
    Proprioception,
};
use crate::core::pose::{quat_xyzw_from_rot6d, rot6d_from_matrix, ACTION_DIM};
use crate::core::text::LanguageEncoder;

fn default_candidates() -> usize {
    32
}
fn default_radius() -> f32 {
    0.03
}

/// Inference settings of the policy (not part of the weights).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyConfig {
    /// Scene box in the base frame: points outside are dropped; translations normalised by it.
    /// Must equal the bounds the model was trained with.
    pub bounds: SceneBounds,
    /// Candidates sampled per decision.
    #[serde(default = "default_candidates")]
    pub candidates: usize,
    /// Steps, η and clipping of the sampler.
    #[serde(default)]
    pub sampler: SamplerConfig,
    /// Seed of the sampling noise (the sequence continues across calls).
    #[serde(default)]
    pub seed: u64,
    /// Candidates whose translations lie within this distance (metres) count as one mode.
    #[serde(default = "default_radius")]
    pub selection_radius_m: f32,
}

impl PolicyConfig {
    /// Defaults: 32 candidates, 10 steps, η 0, clip 1, seed 0, radius 3 cm.
    pub fn new(bounds: SceneBounds) -> Self {
        Self {
            bounds,
            candidates: default_candidates(),
            sampler: SamplerConfig::default(),
            seed: 0,
            selection_radius_m: default_radius(),
        }
    }
}

/// Proprioception vector `[t_norm (3), rot6d (6), gripper_open (1)]`.
pub fn proprio_vector(bounds: &SceneBounds, p: &Proprioception) -> [f32; PROPRIO_DIM] {
    let t = p.tcp_in_base.translation.vector;
    let t_norm = bounds.normalize([t.x as f32, t.y as f32, t.z as f32]);
    let r = rot6d_from_matrix(p.tcp_in_base.rotation.to_rotation_matrix().matrix());
    let mut v = [0.0f32; PROPRIO_DIM];
    v[..3].copy_from_slice(&t_norm);
    for i in 0..6 {
        v[3 + i] = r[i] as f32;
    }
    v[9] = p.gripper_open;
    v
}

/// The denoiser bound to one field, as the sampler's ε model.
pub struct FieldEps<'a> {
    pub model: &'a Model,
    pub field: &'a Field,
    pub ws: &'a mut DenoiserWorkspace,
}

impl EpsModel for FieldEps<'_> {
    fn dim(&self) -> usize {
        ACTION_DIM
    }
    fn predict_eps(&mut self, x_t: &[f32], n: usize, t: usize, eps: &mut [f32]) {
        self.model.denoise_eps(self.field, x_t, n, t, self.ws, eps);
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

fn ms(t: Instant) -> f32 {
    t.elapsed().as_secs_f32() * 1e3
}

/// One stage's network with its workspaces and sampler.
struct Stage {
    model: Model,
    sampler: DdimSampler,
    enc_ws: EncoderWorkspace,
    den_ws: DenoiserWorkspace,
    field: Field,
    actions: Vec<f32>,
    open: Vec<f32>,
    collision: Vec<f32>,
}

/// A stage's candidates in the frame its translations were decoded to, before ranking.
struct StageOutput {
    positions: Vec<[f64; 3]>,
    candidates: Vec<Candidate>,
    /// Featurizer, planes and tokens (`Model::embed`).
    embed_ms: f32,
    /// The transformer and the field (`Model::transform`).
    encode_ms: f32,
    sample_ms: f32,
}

impl Stage {
    fn new(model: Model, cfg: &PolicyConfig) -> Result<Self, ModelError> {
        let mcfg = model.config().clone();
        let sampler = DdimSampler::new(model.schedule(), &cfg.sampler)?;
        let n = cfg.candidates;
        Ok(Self {
            enc_ws: EncoderWorkspace::new(&mcfg),
            den_ws: DenoiserWorkspace::new(&mcfg, n),
            field: Field::new(&mcfg),
            actions: vec![0.0; n * ACTION_DIM],
            open: vec![0.0; n],
            collision: vec![0.0; n],
            model,
            sampler,
        })
    }

    /// Samples `n` actions from the current field into `self.actions` (allocation-free in
    /// steady state).
    fn sample(&mut self, n: usize, rng: &mut ChaCha8Rng, samp_ws: &mut SamplerWorkspace) {
        let mut eps = FieldEps { model: &self.model, field: &self.field, ws: &mut self.den_ws };
        self.sampler.sample(&mut eps, &mut self.actions, n, rng, samp_ws);
    }

    /// Encodes `input`, samples `n` candidates and reads their heads; `to_base` maps a
    /// translation in metres of this stage's scene box to the base frame.
    fn run(
        &mut self,
        input: &EncoderInput<'_>,
        bounds: &SceneBounds,
        n: usize,
        rng: &mut ChaCha8Rng,
        samp_ws: &mut SamplerWorkspace,
        to_base: impl Fn([f32; 3]) -> [f32; 3],
    ) -> Result<StageOutput, PolicyError> {
        let t0 = Instant::now();
        self.model
            .embed(input, &mut self.enc_ws)
            .map_err(|e| PolicyError::InvalidObservation(e.to_string()))?;
        let embed_ms = ms(t0);
        let t1 = Instant::now();
        self.model.transform(&mut self.enc_ws, &mut self.field);
        let encode_ms = ms(t1);
        let t2 = Instant::now();
        self.sample(n, rng, samp_ws);
        self.model.head_logits(
            &self.field,
            &self.actions,
            ACTION_DIM,
            n,
            &mut self.den_ws,
            &mut self.open,
            &mut self.collision,
        );
        let mut positions = Vec::with_capacity(n);
        let mut candidates = Vec::with_capacity(n);
        for i in 0..n {
            let a = &self.actions[i * ACTION_DIM..(i + 1) * ACTION_DIM];
            if a.iter().any(|v| !v.is_finite()) {
                return Err(PolicyError::NonFiniteAction);
            }
            let p = to_base(bounds.denormalize([a[0], a[1], a[2]]));
            let position = [p[0] as f64, p[1] as f64, p[2] as f64];
            let mut r6 = [0.0f64; 6];
            for k in 0..6 {
                r6[k] = a[3 + k] as f64;
            }
            let q = quat_xyzw_from_rot6d(&r6);
            if q.iter().chain(&position).any(|v| !v.is_finite()) {
                return Err(PolicyError::NonFiniteAction);
            }
            positions.push(position);
            candidates.push(Candidate {
                position,
                orientation_xyzw: q,
                gripper_open_prob: sigmoid(self.open[i]),
                collision_prob: sigmoid(self.collision[i]),
                density: 0.0,
            });
        }
        Ok(StageOutput { positions, candidates, embed_ms, encode_ms, sample_ms: ms(t2) })
    }
}

/// The candidates of a stage, densest first (within `radius_m` of each other, metres).
fn ranked(out: StageOutput, radius_m: f64) -> Vec<Candidate> {
    let ranking = rank_by_density(&out.positions, radius_m);
    let mut candidates = out.candidates;
    for (c, d) in candidates.iter_mut().zip(&ranking.density) {
        c.density = *d;
    }
    ranking.order.iter().map(|&i| candidates[i].clone()).collect()
}

/// PDFactor as a [`Policy`]: one stage, or two (PDFactor-2, [`Self::with_fine_stage`]).
pub struct PdfactorPolicy {
    coarse: Stage,
    /// The second stage and its zoom factor.
    fine: Option<(Stage, f32)>,
    encoder: Box<dyn LanguageEncoder>,
    cfg: PolicyConfig,
    rng: ChaCha8Rng,
    samp_ws: SamplerWorkspace,
    xyz_norm: Vec<[f32; 3]>,
}

impl PdfactorPolicy {
    /// Errors when the encoder's width differs from the model's `lang_dim`, a setting is out
    /// of range, or `model` is a second stage (it has a zoom factor).
    pub fn new(
        model: Model,
        encoder: Box<dyn LanguageEncoder>,
        cfg: PolicyConfig,
    ) -> Result<Self, ModelError> {
        let mcfg = model.config().clone();
        if let Some(z) = model.zoom() {
            return Err(ModelError::Config(format!(
                "these weights are a second stage (zoom {z}), not a first: run them with \
                 policy.stages 2 as policy.fine_weights"
            )));
        }
        if encoder.dim() != mcfg.lang_dim {
            return Err(ModelError::Config(format!(
                "language encoder {} gives {}-d features, the model expects {}",
                encoder.describe(),
                encoder.dim(),
                mcfg.lang_dim
            )));
        }
        if cfg.candidates == 0 {
            return Err(ModelError::Config("candidates must be at least 1".into()));
        }
        if !(cfg.selection_radius_m.is_finite() && cfg.selection_radius_m > 0.0) {
            return Err(ModelError::Config(format!(
                "selection_radius_m must be > 0, got {}",
                cfg.selection_radius_m
            )));
        }
        SceneBounds::new(cfg.bounds.min, cfg.bounds.max)?;
        Ok(Self {
            coarse: Stage::new(model, &cfg)?,
            fine: None,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            samp_ws: SamplerWorkspace::default(),
            xyz_norm: Vec::new(),
            encoder,
            cfg,
        })
    }

    /// Adds PDFactor-2's second stage: `fine` (a model with a zoom factor, `zoom`) refines
    /// every decision in the view zoomed in on the first stage's choice; its candidates are
    /// the proposal's. Errors when `fine` has no zoom factor or another language width.
    pub fn with_fine_stage(mut self, fine: Model) -> Result<Self, ModelError> {
        let Some(zoom) = fine.zoom() else {
            return Err(ModelError::Config(
                "the second stage's weights have no zoom factor (pdfactor_zoom): they are a \
                 first stage"
                    .into(),
            ));
        };
        crate::core::model::zoom::check_zoom(zoom)?;
        if fine.config().lang_dim != self.encoder.dim() {
            return Err(ModelError::Config(format!(
                "the second stage expects {}-d language features, the encoder gives {}",
                fine.config().lang_dim,
                self.encoder.dim()
            )));
        }
        self.fine = Some((Stage::new(fine, &self.cfg)?, zoom));
        Ok(self)
    }

    /// Loads a weights file (config from its metadata).
    pub fn from_weights_file(
        path: &Path,
        encoder: Box<dyn LanguageEncoder>,
        cfg: PolicyConfig,
    ) -> Result<Self, ModelError> {
        Self::new(Model::load(path)?, encoder, cfg)
    }

    /// Seeded random weights (training initialisation): plumbing only, `info().trained` false.
    pub fn random(
        model_cfg: ModelConfig,
        seed: u64,
        encoder: Box<dyn LanguageEncoder>,
        cfg: PolicyConfig,
    ) -> Result<Self, ModelError> {
        Self::new(Model::random(model_cfg, seed)?, encoder, cfg)
    }

    /// The first stage's model.
    pub fn model(&self) -> &Model {
        &self.coarse.model
    }

    /// The second stage's model, when there is one.
    pub fn fine_model(&self) -> Option<&Model> {
        self.fine.as_ref().map(|(s, _)| &s.model)
    }

    pub fn config(&self) -> &PolicyConfig {
        &self.cfg
    }

    /// The first stage's field of the last `act` call.
    pub fn field(&self) -> &Field {
        &self.coarse.field
    }

    fn act_inner(&mut self, obs: &Observation<'_>) -> Result<ActionProposal, PolicyError> {
        let t0 = Instant::now();
        if obs.instruction.trim().is_empty() {
            return Err(PolicyError::EmptyInstruction);
        }
        let bounds = self.cfg.bounds;
        let proprio = proprio_vector(&bounds, obs.proprio);
        if proprio.iter().any(|v| !v.is_finite()) {
            return Err(PolicyError::InvalidObservation("non-finite proprioception".into()));
        }
        if obs.cloud.rgb.len() != obs.cloud.xyz.len() {
            return Err(PolicyError::InvalidObservation(format!(
                "{} colours for {} points",
                obs.cloud.rgb.len(),
                obs.cloud.xyz.len()
            )));
        }
        if let Some(g) = &obs.cloud.grid {
            if g.pixel.len() != obs.cloud.xyz.len() {
                return Err(PolicyError::InvalidObservation(format!(
                    "grid has {} pixel indices for {} points",
                    g.pixel.len(),
                    obs.cloud.xyz.len()
                )));
            }
        }
        let cloud = obs.cloud.crop(&bounds);
        if cloud.is_empty() {
            return Err(PolicyError::EmptySceneAfterCrop);
        }
        self.xyz_norm.clear();
        self.xyz_norm.extend(cloud.xyz.iter().map(|p| bounds.normalize(*p)));
        let lang = self.encoder.encode(obs.instruction)?;
        let mcfg = self.coarse.model.config();
        if lang.dim != mcfg.lang_dim || lang.data.len() < lang.n_tokens * lang.dim {
            return Err(PolicyError::LanguageShape(format!(
                "encoder returned {} tokens of width {} ({} numbers), model expects width {}",
                lang.n_tokens,
                lang.dim,
                lang.data.len(),
                mcfg.lang_dim
            )));
        }
        let input = EncoderInput {
            xyz_norm: &self.xyz_norm,
            rgb: &cloud.rgb,
            grid: cloud.grid.as_ref(),
            lang: &lang.data,
            n_lang: lang.n_tokens.min(mcfg.max_lang_tokens),
            proprio,
        };
        let n = self.cfg.candidates;
        let radius_m = self.cfg.selection_radius_m as f64;
        let mut prepare_ms = ms(t0);
        let out = self.coarse.run(&input, &bounds, n, &mut self.rng, &mut self.samp_ws, |p| p)?;
        prepare_ms += out.embed_ms;
        let (mut encode_ms, mut sample_ms) = (out.encode_ms, out.sample_ms);
        let mut ordered = ranked(out, radius_m);
        if let Some((fine, zoom)) = self.fine.as_mut() {
            // PDFactor-2: the same observation zoomed in on the first stage's choice.
            let t_view = Instant::now();
            let p = ordered[0].position;
            let view = ZoomView::new(&bounds, [p[0] as f32, p[1] as f32, p[2] as f32], *zoom);
            let seen = view.view_cloud(&cloud, &bounds);
            // Nothing within the view (a target in free space): the first stage's answer
            // stands, as the trainer leaves such keyframes out of the second stage's data.
            if !seen.is_empty() {
                self.xyz_norm.clear();
                self.xyz_norm.extend(seen.xyz.iter().map(|p| bounds.normalize(*p)));
                let t = obs.proprio.tcp_in_base.translation.vector;
                let mut fine_proprio = proprio;
                fine_proprio[..3].copy_from_slice(
                    &bounds.normalize(view.to_view([t.x as f32, t.y as f32, t.z as f32])),
                );
                let fcfg = fine.model.config();
                let input = EncoderInput {
                    xyz_norm: &self.xyz_norm,
                    rgb: &seen.rgb,
                    grid: seen.grid.as_ref(),
                    lang: &lang.data,
                    n_lang: lang.n_tokens.min(fcfg.max_lang_tokens),
                    proprio: fine_proprio,
                };
                prepare_ms += ms(t_view);
                let out = fine.run(&input, &bounds, n, &mut self.rng, &mut self.samp_ws, |v| {
                    view.to_base(v)
                })?;
                prepare_ms += out.embed_ms;
                encode_ms += out.encode_ms;
                sample_ms += out.sample_ms;
                // The radius in the view, as the trainer ranks the second stage's samples.
                ordered = ranked(out, radius_m / *zoom as f64);
            } else {
                prepare_ms += ms(t_view);
            }
        }
        let chosen = ordered[0].clone();
        Ok(ActionProposal {
            gripper_open: chosen.gripper_open_prob > 0.5,
            collision_avoidance: chosen.collision_prob > 0.5,
            confidence: chosen.density,
            chosen,
            candidates: ordered,
            timing: InferenceTiming { prepare_ms, encode_ms, sample_ms },
        })
    }
}

impl Policy for PdfactorPolicy {
    fn act(&mut self, obs: &Observation<'_>) -> Result<ActionProposal, PolicyError> {
        self.act_inner(obs)
    }

    fn info(&self) -> PolicyInfo {
        let source = |m: &Model| match m.source() {
            WeightsSource::File(p) => (p.clone(), true),
            WeightsSource::Random { seed, .. } => (format!("random weights, seed {seed}"), false),
        };
        let cfg = self.coarse.model.config();
        let (src, mut trained) = source(&self.coarse.model);
        let mut fine = String::new();
        if let Some((stage, zoom)) = &self.fine {
            let (fsrc, ftrained) = source(&stage.model);
            trained &= ftrained;
            fine = format!("; second stage {} at zoom {zoom} ({fsrc})", stage.model.config().name);
        }
        PolicyInfo {
            description: format!(
                "pdfactor {} ({src}{fine}; {} candidates x {} steps; text: {})",
                cfg.name,
                self.cfg.candidates,
                self.coarse.sampler.num_steps(),
                self.encoder.describe()
            ),
            trained,
        }
    }
}

/// Test-only helpers shared with other test modules.
#[cfg(test)]
pub(crate) mod test_support {
    use crate::core::text::LanguageEncoder;

    /// Test-only stand-in text encoder: one token per
    /// whitespace-separated word plus [CLS]/[SEP]-like end tokens, features from a hash of the
    /// word. Not a language model: it only lets the rest of the pipeline run without the real
    /// encoder.
    #[derive(Debug, Clone)]
    pub(crate) struct HashTextEncoder {
        pub dim: usize,
    }

    impl LanguageEncoder for HashTextEncoder {
        fn dim(&self) -> usize {
            self.dim
        }
        fn encode(
            &mut self,
            text: &str,
        ) -> Result<crate::core::text::TokenFeatures, crate::core::text::TextError> {
            let words: Vec<&str> = text.split_whitespace().collect();
            if words.is_empty() {
                return Err(crate::core::text::TextError::Empty);
            }
            let n = words.len() + 2;
            let mut data = Vec::with_capacity(n * self.dim);
            for t in 0..n {
                let word = if t == 0 {
                    "[CLS]"
                } else if t == n - 1 {
                    "[SEP]"
                } else {
                    words[t - 1]
                };
                let mut h: u64 = 0xcbf29ce484222325;
                for b in word.bytes() {
                    h = (h ^ b as u64).wrapping_mul(0x100000001b3);
                }
                for _ in 0..self.dim {
                    h = h.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    data.push(((h >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0);
                }
            }
            Ok(crate::core::text::TokenFeatures { n_tokens: n, dim: self.dim, data })
        }
        fn describe(&self) -> String {
            format!("hash stand-in encoder ({}-d, not a language model)", self.dim)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::test_support::HashTextEncoder;
    use super::*;
    use crate::core::cloud::{Grid, PointCloud};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    fn bounds() -> SceneBounds {
        SceneBounds::new([-0.3, -0.5, 0.6], [0.7, 0.5, 1.6]).unwrap()
    }

    fn cloud(organized: bool) -> PointCloud {
        let (h, w) = (60, 80);
        let mut c = PointCloud::default();
        let mut pixel = vec![];
        for r in 0..h {
            for col in 0..w {
                if (r * 7 + col * 3) % 11 == 0 {
                    continue; // some invalid pixels
                }
                let x = -0.4 + 1.2 * col as f32 / w as f32;
                let y = -0.6 + 1.2 * r as f32 / h as f32;
                let z = 0.7 + 0.3 * ((r + col) % 10) as f32 / 10.0;
                c.xyz.push([x, y, z]);
                c.rgb.push([(r * 4) as u8, (col * 3) as u8, 128]);
                pixel.push((r * w + col) as u32);
            }
        }
        if organized {
            c.grid = Some(Grid::single(h, w, pixel));
        }
        c.frame_id = "base_link".into();
        c
    }

    fn proprio() -> Proprioception {
        Proprioception {
            tcp_in_base: Isometry3::from_parts(
                Translation3::new(0.2, 0.0, 1.1),
                UnitQuaternion::from_euler_angles(3.1, 0.0, 0.2),
            ),
            gripper_open: 1.0,
        }
    }

    fn policy(seed: u64, dense: bool) -> PdfactorPolicy {
        let mcfg = ModelConfig::micro();
        let model = if dense {
            Model::random_dense(mcfg, 5).unwrap()
        } else {
            Model::random(mcfg, 5).unwrap()
        };
        let mut cfg = PolicyConfig::new(bounds());
        cfg.candidates = 16;
        cfg.seed = seed;
        PdfactorPolicy::new(model, Box::new(HashTextEncoder { dim: 384 }), cfg).unwrap()
    }

    #[test]
    fn act_produces_a_consistent_proposal() {
        for organized in [false, true] {
            let mut p = policy(1, true);
            let c = cloud(organized);
            let pr = proprio();
            let obs = Observation {
                cloud: &c,
                instruction: "put the red block in the bowl",
                proprio: &pr,
            };
            let a = p.act(&obs).unwrap();
            assert_eq!(a.candidates.len(), 16);
            assert_eq!(a.chosen, a.candidates[0]);
            assert_eq!(a.confidence, a.chosen.density);
            for w in a.candidates.windows(2) {
                assert!(w[0].density >= w[1].density);
            }
            for cand in &a.candidates {
                assert!(bounds().contains_f64(&cand.position), "{:?}", cand.position);
                let q = cand.orientation_xyzw;
                let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
                assert!((norm - 1.0).abs() < 1e-6 && q[3] >= 0.0);
                assert!(
                    (0.0..=1.0).contains(&cand.gripper_open_prob)
                        && (0.0..=1.0).contains(&cand.collision_prob)
                );
                assert!(cand.density > 0.0 && cand.density <= 1.0);
            }
            assert_eq!(a.gripper_open, a.chosen.gripper_open_prob > 0.5);
            assert!(
                a.timing.encode_ms > 0.0 && a.timing.sample_ms > 0.0 && a.timing.prepare_ms > 0.0
            );
            // Same seed → same answer; the stream continues across calls.
            let mut q = policy(1, true);
            let b = q.act(&obs).unwrap();
            assert_eq!(a.candidates, b.candidates);
            let b2 = q.act(&obs).unwrap();
            assert_ne!(b.candidates, b2.candidates);
        }
    }

    fn two_stage(seed: u64) -> PdfactorPolicy {
        let fine = Model::random_dense(ModelConfig::micro(), 9).unwrap().with_zoom(Some(4.0));
        policy(seed, true).with_fine_stage(fine).unwrap()
    }

    #[test]
    fn the_second_stage_answers_inside_the_view_of_the_first_stages_choice() {
        let c = cloud(true);
        let pr = proprio();
        let obs = Observation { cloud: &c, instruction: "pick the red block", proprio: &pr };
        // The first stage draws the same noise alone and before a second stage.
        let first = policy(6, true).act(&obs).unwrap().chosen.position;
        let mut p = two_stage(6);
        let a = p.act(&obs).unwrap();
        assert_eq!(a.candidates.len(), 16);
        let view =
            ZoomView::new(&bounds(), [first[0] as f32, first[1] as f32, first[2] as f32], 4.0);
        assert!(!view.view_cloud(&c.crop(&bounds()), &bounds()).is_empty(), "{first:?}");
        let half = bounds().size().map(|s| s / 8.0 + 1e-5);
        for cand in &a.candidates {
            let d = [0, 1, 2].map(|k| (cand.position[k] - first[k]).abs() as f32);
            assert!((0..3).all(|k| d[k] <= half[k]), "{:?} vs {first:?}", cand.position);
            let v = view.to_view(cand.position.map(|x| x as f32));
            assert!(bounds().contains(&v), "{v:?}");
        }
        assert_ne!(a.chosen.position, first);
        let info = p.info();
        assert!(info.description.contains("second stage micro at zoom 4"), "{}", info.description);
        // Deterministic given the seed, like one stage.
        assert_eq!(two_stage(6).act(&obs).unwrap().candidates, a.candidates);
    }

    #[test]
    fn stages_are_not_interchangeable() {
        let enc = || Box::new(HashTextEncoder { dim: 384 });
        let fine = Model::random(ModelConfig::micro(), 1).unwrap().with_zoom(Some(3.0));
        let e = PdfactorPolicy::new(fine, enc(), PolicyConfig::new(bounds())).err().unwrap();
        assert!(e.to_string().contains("second stage"), "{e}");
        let not_fine = Model::random(ModelConfig::micro(), 1).unwrap();
        let e = policy(1, false).with_fine_stage(not_fine).err().unwrap();
        assert!(e.to_string().contains("no zoom factor"), "{e}");
    }

    #[test]
    fn training_init_policy_runs_and_reports_untrained() {
        let mut p = policy(2, false);
        let c = cloud(true);
        let pr = proprio();
        let a = p
            .act(&Observation { cloud: &c, instruction: "open the drawer", proprio: &pr })
            .unwrap();
        assert_eq!(a.candidates.len(), 16);
        let info = p.info();
        assert!(!info.trained);
        assert!(info.description.contains("micro"), "{}", info.description);
    }

    #[test]
    fn bad_observations_are_errors() {
        let mut p = policy(3, true);
        let pr = proprio();
        let c = cloud(false);
        assert!(matches!(
            p.act(&Observation { cloud: &c, instruction: "  ", proprio: &pr }),
            Err(PolicyError::EmptyInstruction)
        ));
        let mut far = c.clone();
        for q in far.xyz.iter_mut() {
            q[2] += 10.0;
        }
        assert!(matches!(
            p.act(&Observation { cloud: &far, instruction: "pick", proprio: &pr }),
            Err(PolicyError::EmptySceneAfterCrop)
        ));
        let mut broken = cloud(true);
        broken.grid.as_mut().unwrap().pixel.pop();
        assert!(matches!(
            p.act(&Observation { cloud: &broken, instruction: "pick", proprio: &pr }),
            Err(PolicyError::InvalidObservation(_))
        ));
        let mut out_of_grid = cloud(true);
        let inside = out_of_grid.xyz.iter().position(|q| bounds().contains(q)).unwrap();
        out_of_grid.grid.as_mut().unwrap().pixel[inside] = 1_000_000;
        assert!(matches!(
            p.act(&Observation { cloud: &out_of_grid, instruction: "pick", proprio: &pr }),
            Err(PolicyError::InvalidObservation(_))
        ));
        let mut nan = proprio();
        nan.gripper_open = f32::NAN;
        assert!(matches!(
            p.act(&Observation { cloud: &c, instruction: "pick", proprio: &nan }),
            Err(PolicyError::InvalidObservation(_))
        ));
    }

    #[test]
    fn encoder_width_must_match() {
        let model = Model::random(ModelConfig::micro(), 1).unwrap();
        let r = PdfactorPolicy::new(
            model,
            Box::new(HashTextEncoder { dim: 512 }),
            PolicyConfig::new(bounds()),
        );
        assert!(r.is_err());
    }

    #[test]
    fn policy_config_serde_defaults() {
        let j = r#"{"bounds":{"min":[-0.3,-0.5,0.6],"max":[0.7,0.5,1.6]}}"#;
        let c: PolicyConfig = serde_json::from_str(j).unwrap();
        assert_eq!(c, PolicyConfig::new(bounds()));
    }

    #[test]
    fn steady_state_sampling_does_not_allocate() {
        let mut p = policy(4, true);
        let c = cloud(false);
        let pr = proprio();
        p.act(&Observation { cloud: &c, instruction: "stack the blocks", proprio: &pr }).unwrap();
        let n = p.cfg.candidates;
        // Warm-up of any lazily grown buffer.
        p.coarse.sample(n, &mut p.rng, &mut p.samp_ws);
        let before = crate::core::model::alloc_counter::count();
        p.coarse.sample(n, &mut p.rng, &mut p.samp_ws);
        let after = crate::core::model::alloc_counter::count();
        assert_eq!(after - before, 0, "allocations in the sampling loop");
    }
}
