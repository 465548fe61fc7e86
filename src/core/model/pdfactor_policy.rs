//! [`PdfactorPolicy`]: the PDFactor network + few-step sampler as a [`Policy`].
//!
//! `act`: crop the cloud to the scene bounds, normalise, encode the instruction (the encoder
//! caches per string), run the encoder once, sample `candidates` actions in one batch (the
//! latent re-sampled at each candidate's translation every step), rank them by the density
//! of their translations, read the gripper/collision heads at each final translation, and
//! convert to metres and quaternions (`crate::core::pose`).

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

/// PDFactor as a [`Policy`].
pub struct PdfactorPolicy {
    model: Model,
    encoder: Box<dyn LanguageEncoder>,
    cfg: PolicyConfig,
    sampler: DdimSampler,
    rng: ChaCha8Rng,
    enc_ws: EncoderWorkspace,
    den_ws: DenoiserWorkspace,
    samp_ws: SamplerWorkspace,
    field: Field,
    xyz_norm: Vec<[f32; 3]>,
    actions: Vec<f32>,
    open: Vec<f32>,
    collision: Vec<f32>,
}

impl PdfactorPolicy {
    /// Errors when the encoder's width differs from the model's `lang_dim`, or a setting is
    /// out of range.
    pub fn new(
        model: Model,
        encoder: Box<dyn LanguageEncoder>,
        cfg: PolicyConfig,
    ) -> Result<Self, ModelError> {
        let mcfg = model.config().clone();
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
        let sampler = DdimSampler::new(model.schedule(), &cfg.sampler)?;
        let n = cfg.candidates;
        Ok(Self {
            enc_ws: EncoderWorkspace::new(&mcfg),
            den_ws: DenoiserWorkspace::new(&mcfg, n),
            samp_ws: SamplerWorkspace::default(),
            field: Field::new(&mcfg),
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            xyz_norm: Vec::new(),
            actions: vec![0.0; n * ACTION_DIM],
            open: vec![0.0; n],
            collision: vec![0.0; n],
            model,
            encoder,
            cfg,
            sampler,
        })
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

    pub fn model(&self) -> &Model {
        &self.model
    }

    pub fn config(&self) -> &PolicyConfig {
        &self.cfg
    }

    /// The field of the last `act` call.
    pub fn field(&self) -> &Field {
        &self.field
    }

    /// Samples `candidates` actions from the current field into `self.actions`
    /// (allocation-free in steady state).
    fn sample(&mut self) {
        let n = self.cfg.candidates;
        let mut eps = FieldEps { model: &self.model, field: &self.field, ws: &mut self.den_ws };
        self.sampler.sample(&mut eps, &mut self.actions, n, &mut self.rng, &mut self.samp_ws);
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
        let mcfg = self.model.config();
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
        self.model
            .embed(&input, &mut self.enc_ws)
            .map_err(|e| PolicyError::InvalidObservation(e.to_string()))?;
        let prepare_ms = ms(t0);
        let t1 = Instant::now();
        self.model.transform(&mut self.enc_ws, &mut self.field);
        let encode_ms = ms(t1);
        let t2 = Instant::now();
        self.sample();
        let n = self.cfg.candidates;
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
            let p = bounds.denormalize([a[0], a[1], a[2]]);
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
        let ranking = rank_by_density(&positions, self.cfg.selection_radius_m as f64);
        for (c, d) in candidates.iter_mut().zip(&ranking.density) {
            c.density = *d;
        }
        let ordered: Vec<Candidate> =
            ranking.order.iter().map(|&i| candidates[i].clone()).collect();
        let chosen = ordered[0].clone();
        let sample_ms = ms(t2);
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
        let cfg = self.model.config();
        let (src, trained) = match self.model.source() {
            WeightsSource::File(p) => (p.clone(), true),
            WeightsSource::Random { seed, .. } => (format!("random weights, seed {seed}"), false),
        };
        PolicyInfo {
            description: format!(
                "pdfactor {} ({src}; {} candidates x {} steps; text: {})",
                cfg.name,
                self.cfg.candidates,
                self.sampler.num_steps(),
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
        p.sample(); // warm-up of any lazily grown buffer
        let before = crate::core::model::alloc_counter::count();
        p.sample();
        let after = crate::core::model::alloc_counter::count();
        assert_eq!(after - before, 0, "allocations in the sampling loop");
    }
}
