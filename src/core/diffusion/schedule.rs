//! DDPM noise schedules and the DDPM posterior.
//!
//! Indexing follows diffusers: training timesteps `t = 0 .. T-1`, `β_t` the variance added at
//! step `t`, `ᾱ_t = Π_{s ≤ t} (1 − β_s)` (so `t = 0` is the least noisy level), and
//! `ᾱ_{-1} = 1` (the clean data). `x_t = √ᾱ_t x_0 + √(1 − ᾱ_t) ε`.

use serde::{Deserialize, Serialize};

use super::DiffusionError;

/// Which β schedule, with diffusers' names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScheduleKind {
    /// `β_t = linspace(beta_start, beta_end, T)`.
    Linear,
    /// `β_t = linspace(√beta_start, √beta_end, T)²`.
    ScaledLinear,
    /// Nichol & Dhariwal's cosine schedule: `ᾱ(s) = cos²((s + 0.008)/1.008 · π/2)`,
    /// `β_t = min(1 − ᾱ((t+1)/T)/ᾱ(t/T), 0.999)`. `beta_start`/`beta_end` are unused.
    #[serde(rename = "squaredcos_cap_v2")]
    SquaredcosCapV2,
}

/// The training-time diffusion process (part of the model config: the trainer and the
/// sampler must agree on it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DiffusionConfig {
    /// Number of training timesteps `T`.
    pub train_steps: usize,
    pub schedule: ScheduleKind,
    pub beta_start: f64,
    pub beta_end: f64,
}

impl Default for DiffusionConfig {
    fn default() -> Self {
        Self {
            train_steps: 100,
            schedule: ScheduleKind::SquaredcosCapV2,
            beta_start: 1e-4,
            beta_end: 0.02,
        }
    }
}

/// β and ᾱ for every training timestep (f64: the few-step coefficients are ratios of them).
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseSchedule {
    betas: Vec<f64>,
    alphas_cumprod: Vec<f64>,
}

/// Coefficients of the DDPM posterior `q(x_{t−1} | x_t, x_0) = N(c0·x_0 + ct·x_t, var)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Posterior {
    pub coef_x0: f64,
    pub coef_xt: f64,
    pub variance: f64,
}

/// `ᾱ(s)` of the cosine schedule, `s ∈ [0, 1]`.
pub fn cosine_alpha_bar(s: f64) -> f64 {
    let c = ((s + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2).cos();
    c * c
}

impl NoiseSchedule {
    pub fn new(cfg: &DiffusionConfig) -> Result<Self, DiffusionError> {
        let t = cfg.train_steps;
        if t == 0 {
            return Err(DiffusionError::Config("train_steps must be at least 1".into()));
        }
        let betas = match cfg.schedule {
            ScheduleKind::Linear | ScheduleKind::ScaledLinear => {
                let (b0, b1) = (cfg.beta_start, cfg.beta_end);
                if !(b0.is_finite() && b1.is_finite() && b0 > 0.0 && b1 < 1.0 && b0 <= b1) {
                    return Err(DiffusionError::Config(format!(
                        "need 0 < beta_start <= beta_end < 1, got {b0} and {b1}"
                    )));
                }
                let lin = |a: f64, b: f64, i: usize| {
                    if t == 1 {
                        a
                    } else {
                        a + (b - a) * i as f64 / (t - 1) as f64
                    }
                };
                if cfg.schedule == ScheduleKind::Linear {
                    (0..t).map(|i| lin(b0, b1, i)).collect()
                } else {
                    (0..t).map(|i| lin(b0.sqrt(), b1.sqrt(), i).powi(2)).collect()
                }
            }
            ScheduleKind::SquaredcosCapV2 => (0..t)
                .map(|i| {
                    let s1 = i as f64 / t as f64;
                    let s2 = (i + 1) as f64 / t as f64;
                    (1.0 - cosine_alpha_bar(s2) / cosine_alpha_bar(s1)).min(0.999)
                })
                .collect::<Vec<f64>>(),
        };
        Ok(Self::from_betas(betas))
    }

    /// Any β sequence in (0, 1).
    pub fn from_betas(betas: Vec<f64>) -> Self {
        let mut acc = 1.0;
        let alphas_cumprod = betas
            .iter()
            .map(|b| {
                acc *= 1.0 - b;
                acc
            })
            .collect();
        Self { betas, alphas_cumprod }
    }

    pub fn train_steps(&self) -> usize {
        self.betas.len()
    }

    pub fn beta(&self, t: usize) -> f64 {
        self.betas[t]
    }

    /// `ᾱ_t`; `t = -1` gives 1 (clean data).
    pub fn alpha_bar(&self, t: isize) -> f64 {
        if t < 0 {
            1.0
        } else {
            self.alphas_cumprod[t as usize]
        }
    }

    /// DDPM posterior `q(x_{t−1} | x_t, x_0)` (Ho et al. eq. 6–7) for `t ≥ 0`
    /// (at `t = 0` the posterior is the point mass at `x_0`).
    pub fn posterior(&self, t: usize) -> Posterior {
        let ab = self.alpha_bar(t as isize);
        let ab_prev = self.alpha_bar(t as isize - 1);
        let beta = self.betas[t];
        Posterior {
            coef_x0: ab_prev.sqrt() * beta / (1.0 - ab),
            coef_xt: (1.0 - beta).sqrt() * (1.0 - ab_prev) / (1.0 - ab),
            variance: (1.0 - ab_prev) / (1.0 - ab) * beta,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(kind: ScheduleKind, t: usize, b0: f64, b1: f64) -> DiffusionConfig {
        DiffusionConfig { train_steps: t, schedule: kind, beta_start: b0, beta_end: b1 }
    }

    #[test]
    fn linear_matches_closed_form() {
        let s = NoiseSchedule::new(&cfg(ScheduleKind::Linear, 100, 1e-4, 0.02)).unwrap();
        assert!((s.beta(0) - 1e-4).abs() < 1e-15);
        assert!((s.beta(99) - 0.02).abs() < 1e-15);
        assert!((s.beta(50) - (1e-4 + (0.02 - 1e-4) * 50.0 / 99.0)).abs() < 1e-15);
        // ᾱ_t = exp(Σ log(1 − β)), computed independently.
        let want: f64 = (0..=99)
            .map(|i| (1.0 - (1e-4 + (0.02 - 1e-4) * i as f64 / 99.0)).ln())
            .sum::<f64>()
            .exp();
        assert!((s.alpha_bar(99) - want).abs() < 1e-12);
        assert_eq!(s.alpha_bar(-1), 1.0);
    }

    #[test]
    fn scaled_linear_matches_closed_form() {
        let (b0, b1) = (0.00085f64, 0.012f64);
        let s = NoiseSchedule::new(&cfg(ScheduleKind::ScaledLinear, 1000, b0, b1)).unwrap();
        for &i in &[0usize, 1, 500, 999] {
            let r = b0.sqrt() + (b1.sqrt() - b0.sqrt()) * i as f64 / 999.0;
            assert!((s.beta(i) - r * r).abs() < 1e-15);
        }
        // diffusers' value for ᾱ at t=999 of Stable Diffusion's schedule: 0.0046...
        assert!((s.alpha_bar(999) - 0.004660).abs() < 2e-5, "{}", s.alpha_bar(999));
    }

    #[test]
    fn cosine_matches_closed_form_alpha_bar() {
        for &t in &[10usize, 100, 1000] {
            let s = NoiseSchedule::new(&cfg(ScheduleKind::SquaredcosCapV2, t, 0.0, 0.0)).unwrap();
            // Uncapped steps: the product telescopes to ᾱ((i+1)/T)/ᾱ(0).
            for i in 0..t - 1 {
                let want = cosine_alpha_bar((i + 1) as f64 / t as f64) / cosine_alpha_bar(0.0);
                assert!((s.alpha_bar(i as isize) - want).abs() < 1e-12, "T={t} i={i}");
                assert!(s.beta(i) < 0.999);
            }
            // The last step would be β = 1 (ᾱ(1) = 0) and is capped.
            assert!((s.beta(t - 1) - 0.999).abs() < 1e-15);
            // Betas increase (a wrong integer-division schedule would be flat or zero).
            assert!(s.beta(0) < s.beta(t / 2) && s.beta(t / 2) < s.beta(t - 2));
        }
        let s = NoiseSchedule::new(&cfg(ScheduleKind::SquaredcosCapV2, 100, 0.0, 0.0)).unwrap();
        // A known value: ᾱ at t=49 of T=100 is cos²((0.5+0.008)/1.008·π/2)/cos²(0.008/1.008·π/2).
        assert!((s.alpha_bar(49) - 0.4937).abs() < 1e-3, "{}", s.alpha_bar(49));
    }

    #[test]
    fn posterior_matches_bayes() {
        // q(x_{t-1}|x_t,x_0) ∝ q(x_t|x_{t-1}) q(x_{t-1}|x_0): product of Gaussians in closed form.
        let s = NoiseSchedule::new(&DiffusionConfig::default()).unwrap();
        for &t in &[1usize, 10, 50, 98] {
            let p = s.posterior(t);
            let ab_prev = s.alpha_bar(t as isize - 1);
            let a_t = 1.0 - s.beta(t);
            // prior N(√ab_prev x0, 1−ab_prev), likelihood in x_{t-1}: N(x_t/√a_t, β/a_t)
            let v_prior = 1.0 - ab_prev;
            let v_lik = s.beta(t) / a_t;
            let var = 1.0 / (1.0 / v_prior + 1.0 / v_lik);
            let c0 = var * ab_prev.sqrt() / v_prior;
            let ct = var / (v_lik * a_t.sqrt());
            assert!((p.variance - var).abs() < 1e-12);
            assert!((p.coef_x0 - c0).abs() < 1e-12);
            assert!((p.coef_xt - ct).abs() < 1e-12);
        }
    }

    #[test]
    fn rejects_bad_configs() {
        assert!(NoiseSchedule::new(&cfg(ScheduleKind::Linear, 0, 1e-4, 0.02)).is_err());
        assert!(NoiseSchedule::new(&cfg(ScheduleKind::Linear, 10, 0.5, 0.1)).is_err());
        assert!(NoiseSchedule::new(&cfg(ScheduleKind::ScaledLinear, 10, f64::NAN, 0.1)).is_err());
    }

    #[test]
    fn config_serde_names() {
        let c = DiffusionConfig::default();
        let j = serde_json::to_string(&c).unwrap();
        assert!(j.contains("\"squaredcos_cap_v2\""), "{j}");
        let back: DiffusionConfig = serde_json::from_str(&j).unwrap();
        assert_eq!(back, c);
        let s: DiffusionConfig = serde_json::from_str(r#"{"schedule":"scaled_linear"}"#).unwrap();
        assert_eq!(s.schedule, ScheduleKind::ScaledLinear);
        assert_eq!(s.train_steps, 100);
    }
}
