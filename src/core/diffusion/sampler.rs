//! Strided few-step sampling (DDIM, Song et al. 2021) of a model trained as a T-step DDPM.
//!
//! The sampler visits `S ≤ T` training timesteps with diffusers' "linspace" spacing
//! (`round(linspace(T−1, 0, S))`, e.g. T=100, S=10: 99, 88, …, 11, 0), so it starts from pure
//! noise and its last model call sees the least noisy level, then ends at the clean level
//! (`ᾱ = 1`). (With "trailing" spacing the last call would be at t=9, whose noise std under the
//! cosine schedule, 0.17, exceeds the spread of a tight mode: the final x̂0 is then a posterior
//! mean and the samples come out visibly too narrow.) Each step, for the ε prediction `ε̂ = model(x_t, t)`:
//!
//! ```text
//! x̂0     = (x_t − √(1−ᾱ_t) ε̂) / √ᾱ_t          (optionally clipped to ±clip, then
//!                                              ε̂ = (x_t − √ᾱ_t x̂0) / √(1−ᾱ_t))
//! σ      = η · √((1−ᾱ_s)/(1−ᾱ_t)) · √(1 − ᾱ_t/ᾱ_s)        (s = next timestep)
//! x_s    = √ᾱ_s x̂0 + √(1−ᾱ_s−σ²) ε̂ + σ z,   z ~ N(0, I)
//! ```
//!
//! η = 0 is deterministic DDIM; η = 1 with S = T is exactly DDPM ancestral sampling with the
//! posterior variance (paper eq. 15). The model is a callback ([`EpsModel`]), so the policy
//! re-samples its latent at the current translation inside every call.

use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use super::schedule::NoiseSchedule;
use super::DiffusionError;

/// Something that predicts the noise of a batch of noisy samples.
pub trait EpsModel {
    /// Numbers per sample.
    fn dim(&self) -> usize;
    /// `eps[n × dim] = ε̂(x_t[n × dim], t)` for training timestep `t`. Must not allocate in
    /// steady state if the sampling loop is to stay allocation-free.
    fn predict_eps(&mut self, x_t: &[f32], n: usize, t: usize, eps: &mut [f32]);
}

/// Inference-time sampling settings (not part of the model).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SamplerConfig {
    /// Denoising steps `S` (1 ..= T).
    pub steps: usize,
    /// DDIM η: 0 deterministic, 1 DDPM-like stochastic.
    pub eta: f32,
    /// Clip the predicted clean sample to ±this (the action space is [-1, 1]); `None` = off.
    pub clip_sample: Option<f32>,
}

impl Default for SamplerConfig {
    fn default() -> Self {
        Self { steps: 10, eta: 0.0, clip_sample: Some(1.0) }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct StepCoefs {
    t: usize,
    sqrt_ab: f32,
    sqrt_1m_ab: f32,
    sqrt_ab_next: f32,
    dir: f32,
    sigma: f32,
}

/// A precomputed strided schedule; cheap to clone.
#[derive(Debug, Clone, PartialEq)]
pub struct DdimSampler {
    steps: Vec<StepCoefs>,
    clip: Option<f32>,
    eta: f32,
}

/// Buffers reused across calls.
#[derive(Debug, Default, Clone)]
pub struct SamplerWorkspace {
    eps: Vec<f32>,
}

/// diffusers' "linspace" timestep spacing, highest first: `round(linspace(T−1, 0, S))`;
/// a single step uses `T−1`.
pub fn linspace_timesteps(train_steps: usize, steps: usize) -> Vec<usize> {
    if steps <= 1 {
        return vec![train_steps.saturating_sub(1)];
    }
    let last = (train_steps - 1) as f64;
    (0..steps).map(|i| (last * (1.0 - i as f64 / (steps - 1) as f64)).round() as usize).collect()
}

impl DdimSampler {
    pub fn new(schedule: &NoiseSchedule, cfg: &SamplerConfig) -> Result<Self, DiffusionError> {
        let big_t = schedule.train_steps();
        if cfg.steps == 0 || cfg.steps > big_t {
            return Err(DiffusionError::Config(format!(
                "sampling steps must be in 1..={big_t}, got {}",
                cfg.steps
            )));
        }
        if !(cfg.eta.is_finite() && cfg.eta >= 0.0) {
            return Err(DiffusionError::Config(format!(
                "eta must be finite and >= 0, got {}",
                cfg.eta
            )));
        }
        if let Some(c) = cfg.clip_sample {
            if !(c.is_finite() && c > 0.0) {
                return Err(DiffusionError::Config(format!("clip_sample must be > 0, got {c}")));
            }
        }
        let ts = linspace_timesteps(big_t, cfg.steps);
        let eta = cfg.eta as f64;
        let steps = ts
            .iter()
            .enumerate()
            .map(|(i, &t)| {
                let next: isize = if i + 1 < ts.len() { ts[i + 1] as isize } else { -1 };
                let ab = schedule.alpha_bar(t as isize);
                let ab_next = schedule.alpha_bar(next);
                let var = ((1.0 - ab_next) / (1.0 - ab) * (1.0 - ab / ab_next)).max(0.0);
                let sigma = eta * var.sqrt();
                let dir = (1.0 - ab_next - sigma * sigma).max(0.0).sqrt();
                StepCoefs {
                    t,
                    sqrt_ab: ab.sqrt() as f32,
                    sqrt_1m_ab: (1.0 - ab).sqrt() as f32,
                    sqrt_ab_next: ab_next.sqrt() as f32,
                    dir: dir as f32,
                    sigma: sigma as f32,
                }
            })
            .collect();
        Ok(Self { steps, clip: cfg.clip_sample, eta: cfg.eta })
    }

    /// Training timesteps visited, highest first.
    pub fn timesteps(&self) -> impl Iterator<Item = usize> + '_ {
        self.steps.iter().map(|s| s.t)
    }

    pub fn num_steps(&self) -> usize {
        self.steps.len()
    }

    pub fn eta(&self) -> f32 {
        self.eta
    }

    /// Fills `x` with standard normal noise (the start `x_T`).
    pub fn draw_noise<R: Rng + ?Sized>(x: &mut [f32], rng: &mut R) {
        for v in x.iter_mut() {
            *v = rng.sample(StandardNormal);
        }
    }

    /// Denoises `x` (n samples of `model.dim()`, initially `x_T`) in place. Allocation-free
    /// once `ws` has grown to this batch size.
    pub fn run<M: EpsModel + ?Sized, R: Rng + ?Sized>(
        &self,
        model: &mut M,
        x: &mut [f32],
        n: usize,
        rng: &mut R,
        ws: &mut SamplerWorkspace,
    ) {
        let len = n * model.dim();
        let x = &mut x[..len];
        if ws.eps.len() < len {
            ws.eps.resize(len, 0.0);
        }
        let eps = &mut ws.eps[..len];
        for s in &self.steps {
            model.predict_eps(x, n, s.t, eps);
            for (xv, ev) in x.iter_mut().zip(eps.iter_mut()) {
                let mut x0 = (*xv - s.sqrt_1m_ab * *ev) / s.sqrt_ab;
                if let Some(c) = self.clip {
                    x0 = x0.clamp(-c, c);
                    *ev = (*xv - s.sqrt_ab * x0) / s.sqrt_1m_ab;
                }
                let mut next = s.sqrt_ab_next * x0 + s.dir * *ev;
                if s.sigma > 0.0 {
                    let z: f32 = rng.sample(StandardNormal);
                    next += s.sigma * z;
                }
                *xv = next;
            }
        }
    }

    /// Draws `x_T` and runs the sampler: `x` receives `n` samples.
    pub fn sample<M: EpsModel + ?Sized, R: Rng + ?Sized>(
        &self,
        model: &mut M,
        x: &mut [f32],
        n: usize,
        rng: &mut R,
        ws: &mut SamplerWorkspace,
    ) {
        let len = n * model.dim();
        Self::draw_noise(&mut x[..len], rng);
        self.run(model, x, n, rng, ws);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::diffusion::schedule::{DiffusionConfig, ScheduleKind};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Isotropic Gaussian mixture in `d` dims; its noised marginal at level ᾱ is again a
    /// mixture with means √ᾱ μ_k and variances ᾱ s_k² + 1 − ᾱ, so ε* is closed-form:
    /// ε*(x) = −√(1−ᾱ) ∇log q_t(x).
    struct Mixture {
        d: usize,
        weights: Vec<f64>,
        means: Vec<Vec<f64>>,
        stds: Vec<f64>,
        schedule: NoiseSchedule,
    }

    impl EpsModel for Mixture {
        fn dim(&self) -> usize {
            self.d
        }
        fn predict_eps(&mut self, x_t: &[f32], n: usize, t: usize, eps: &mut [f32]) {
            let ab = self.schedule.alpha_bar(t as isize);
            let a = ab.sqrt();
            let k = self.weights.len();
            for i in 0..n {
                let x = &x_t[i * self.d..(i + 1) * self.d];
                let logw: Vec<f64> = (0..k)
                    .map(|c| {
                        let v = ab * self.stds[c].powi(2) + 1.0 - ab;
                        let sq: f64 =
                            (0..self.d).map(|j| (x[j] as f64 - a * self.means[c][j]).powi(2)).sum();
                        self.weights[c].ln() - 0.5 * self.d as f64 * v.ln() - 0.5 * sq / v
                    })
                    .collect();
                let m = logw.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                let z: f64 = logw.iter().map(|l| (l - m).exp()).sum();
                for j in 0..self.d {
                    let score: f64 = logw
                        .iter()
                        .enumerate()
                        .map(|(c, lw)| {
                            let v = ab * self.stds[c].powi(2) + 1.0 - ab;
                            (lw - m).exp() / z * (-(x[j] as f64 - a * self.means[c][j]) / v)
                        })
                        .sum();
                    eps[i * self.d + j] = (-(1.0 - ab).sqrt() * score) as f32;
                }
            }
        }
    }

    fn mixture(schedule: NoiseSchedule) -> Mixture {
        Mixture {
            d: 3,
            weights: vec![0.3, 0.7],
            means: vec![vec![-0.6, 0.3, 0.5], vec![0.5, -0.4, -0.3]],
            stds: vec![0.15, 0.2],
            schedule,
        }
    }

    /// Few-step DDIM on a T=100 cosine schedule has a discretisation bias even with the exact
    /// ε (checked against an independent numpy implementation): at 10 steps the modes come out
    /// ~20% narrower and ~6% closer to the origin, at 50 steps ~10% narrower. The tolerances
    /// below allow for that and would still catch a wrong schedule, spacing or update.
    fn check_statistics(steps: usize, eta: f32, kind: ScheduleKind) {
        let (mean_tol, std_lo, std_hi) =
            if steps >= 50 { (0.025, 0.8, 1.1) } else { (0.05, 0.65, 1.1) };
        let schedule =
            NoiseSchedule::new(&DiffusionConfig { schedule: kind, ..DiffusionConfig::default() })
                .unwrap();
        let mut model = mixture(schedule.clone());
        let sampler =
            DdimSampler::new(&schedule, &SamplerConfig { steps, eta, clip_sample: None }).unwrap();
        let n = 4000;
        let mut x = vec![0.0f32; n * 3];
        let mut rng = ChaCha8Rng::seed_from_u64(7 + steps as u64);
        let mut ws = SamplerWorkspace::default();
        sampler.sample(&mut model, &mut x, n, &mut rng, &mut ws);
        // Assign each sample to the nearer mean; compare weights, means and stds.
        let mut count = [0usize; 2];
        let mut sum = [[0.0f64; 3]; 2];
        let mut sumsq = [[0.0f64; 3]; 2];
        for i in 0..n {
            let p = &x[i * 3..i * 3 + 3];
            let dist =
                |c: usize| (0..3).map(|j| (p[j] as f64 - model.means[c][j]).powi(2)).sum::<f64>();
            let c = if dist(0) < dist(1) { 0 } else { 1 };
            count[c] += 1;
            for j in 0..3 {
                sum[c][j] += p[j] as f64;
                sumsq[c][j] += (p[j] as f64).powi(2);
            }
        }
        let label = format!("steps={steps} eta={eta} {kind:?}");
        let w0 = count[0] as f64 / n as f64;
        assert!((w0 - 0.3).abs() < 0.045, "{label}: weight {w0}");
        for c in 0..2 {
            let m = count[c] as f64;
            for j in 0..3 {
                let mean = sum[c][j] / m;
                let std = (sumsq[c][j] / m - mean * mean).max(0.0).sqrt();
                assert!(
                    (mean - model.means[c][j]).abs() < mean_tol,
                    "{label}: comp {c} axis {j} mean {mean}"
                );
                let rel = std / model.stds[c];
                assert!(
                    (std_lo..std_hi).contains(&rel),
                    "{label}: comp {c} axis {j} std {std} vs {}",
                    model.stds[c]
                );
            }
        }
    }

    #[test]
    fn mixture_statistics_10_steps() {
        check_statistics(10, 0.0, ScheduleKind::SquaredcosCapV2);
        check_statistics(10, 1.0, ScheduleKind::SquaredcosCapV2);
        check_statistics(10, 0.5, ScheduleKind::SquaredcosCapV2);
    }

    #[test]
    fn mixture_statistics_50_steps() {
        check_statistics(50, 0.0, ScheduleKind::SquaredcosCapV2);
        check_statistics(50, 1.0, ScheduleKind::SquaredcosCapV2);
        check_statistics(50, 0.5, ScheduleKind::SquaredcosCapV2);
    }

    #[test]
    fn eta_one_full_steps_is_ddpm_posterior() {
        let schedule = NoiseSchedule::new(&DiffusionConfig::default()).unwrap();
        let s =
            DdimSampler::new(&schedule, &SamplerConfig { steps: 100, eta: 1.0, clip_sample: None })
                .unwrap();
        assert_eq!(s.timesteps().collect::<Vec<_>>(), (0..100).rev().collect::<Vec<_>>());
        for c in &s.steps[..99] {
            let p = schedule.posterior(c.t);
            // x_s = √ᾱ_s x̂0 + dir·(x_t − √ᾱ_t x̂0)/√(1−ᾱ_t) + σ z  ⇒ coefficients of x_t and x̂0.
            let coef_xt = c.dir as f64 / c.sqrt_1m_ab as f64;
            let coef_x0 =
                c.sqrt_ab_next as f64 - c.dir as f64 * c.sqrt_ab as f64 / c.sqrt_1m_ab as f64;
            assert!((coef_xt - p.coef_xt).abs() < 1e-5, "t={}", c.t);
            assert!((coef_x0 - p.coef_x0).abs() < 1e-5, "t={}", c.t);
            assert!(((c.sigma as f64).powi(2) - p.variance).abs() < 1e-6, "t={}", c.t);
        }
        // Last step lands on the clean sample without noise.
        assert_eq!(s.steps[99].sigma, 0.0);
        assert_eq!(s.steps[99].sqrt_ab_next, 1.0);
    }

    #[test]
    fn linspace_spacing() {
        assert_eq!(linspace_timesteps(100, 10), vec![99, 88, 77, 66, 55, 44, 33, 22, 11, 0]);
        assert_eq!(linspace_timesteps(100, 1), vec![99]);
        let t50 = linspace_timesteps(100, 50);
        assert_eq!((t50[0], t50[1], t50[49]), (99, 97, 0));
        assert_eq!(linspace_timesteps(1000, 3), vec![999, 500, 0]);
        assert_eq!(linspace_timesteps(100, 100), (0..100).rev().collect::<Vec<_>>());
    }

    #[test]
    fn rejects_bad_settings() {
        let schedule = NoiseSchedule::new(&DiffusionConfig::default()).unwrap();
        assert!(
            DdimSampler::new(&schedule, &SamplerConfig { steps: 0, ..Default::default() }).is_err()
        );
        assert!(DdimSampler::new(&schedule, &SamplerConfig { steps: 101, ..Default::default() })
            .is_err());
        assert!(DdimSampler::new(&schedule, &SamplerConfig { eta: -1.0, ..Default::default() })
            .is_err());
        assert!(DdimSampler::new(
            &schedule,
            &SamplerConfig { clip_sample: Some(0.0), ..Default::default() }
        )
        .is_err());
    }

    #[test]
    fn clipping_keeps_samples_in_range() {
        let schedule = NoiseSchedule::new(&DiffusionConfig::default()).unwrap();
        let mut model = mixture(schedule.clone());
        model.means = vec![vec![2.0, 2.0, 2.0], vec![-2.0, 0.0, 0.0]];
        let s = DdimSampler::new(
            &schedule,
            &SamplerConfig { steps: 10, eta: 0.0, clip_sample: Some(1.0) },
        )
        .unwrap();
        let mut x = vec![0.0f32; 300];
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        s.sample(&mut model, &mut x, 100, &mut rng, &mut SamplerWorkspace::default());
        assert!(x.iter().all(|v| v.abs() <= 1.0 + 1e-5));
    }
}
