//! Network hyper-parameters. Stored as JSON in the weights file's metadata, so a file always
//! says which network it holds.

use serde::{Deserialize, Serialize};

use crate::core::diffusion::DiffusionConfig;
use crate::core::model::ModelError;

/// Proprioception vector: normalised TCP translation (3) + 6D rotation (6) + gripper opening (1).
pub const PROPRIO_DIM: usize = 10;

/// Channels of a point before featurisation: RGB (mapped to [-1, 1]) + normalised XYZ.
pub const POINT_IN_DIM: usize = 6;

/// Hyper-parameters of the PDFactor network.
///
/// Axes: x→H, y→W, z→D. The three planes are HW (rows x, cols y), DH
/// (rows z, cols x) and WD (rows y, cols z).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Preset name or free text, for logs.
    pub name: String,
    /// Transformer blocks.
    pub depth: usize,
    /// Token width C'.
    pub width: usize,
    pub heads: usize,
    /// Hidden width of the transformer MLP = `mlp_ratio * width`.
    pub mlp_ratio: usize,
    /// Plane resolution per axis `[H, W, D]` (cells along x, y, z).
    pub plane_res: [usize; 3],
    /// Patch size of the patchify projection (divides every `plane_res`).
    pub patch: usize,
    /// Point-feature width C (output of the featurizer, input of the planes).
    pub point_dim: usize,
    /// Field upsampling factor u: each output token becomes a u×u block of field cells
    /// (1 = field at token resolution, `patch` = field at plane resolution).
    pub field_upsample: usize,
    /// Channels of the triplane field (the latent z).
    pub field_dim: usize,
    /// Residual adaLN blocks of the denoising MLP (paper Table 3: 1/3/5).
    pub denoiser_blocks: usize,
    /// Width of the denoising MLP.
    pub denoiser_width: usize,
    /// Size of the sinusoidal timestep features fed to the time MLP.
    pub time_freq_dim: usize,
    /// Language tokens kept (longer instructions are truncated to the first ones).
    pub max_lang_tokens: usize,
    /// Width of the text encoder's token features (384 for all-MiniLM-L6-v2).
    pub lang_dim: usize,
    /// RoPE base θ.
    pub rope_theta: f32,
    /// Epsilon of every layer norm.
    pub ln_eps: f32,
    /// Training-time diffusion process.
    pub diffusion: DiffusionConfig,
}

impl ModelConfig {
    fn preset(
        name: &str,
        depth: usize,
        width: usize,
        heads: usize,
        plane: usize,
        point_dim: usize,
    ) -> Self {
        Self {
            name: name.to_string(),
            depth,
            width,
            heads,
            mlp_ratio: 4,
            plane_res: [plane; 3],
            patch: 4,
            point_dim,
            field_upsample: 4,
            field_dim: width,
            denoiser_blocks: 3,
            denoiser_width: width,
            time_freq_dim: 256,
            max_lang_tokens: 32,
            lang_dim: 384,
            rope_theta: 10000.0,
            ln_eps: 1e-6,
            diffusion: DiffusionConfig::default(),
        }
    }

    /// For CPU tests and the simulated cell: 4 layers, width 128, 4 heads, planes 32², patch 4.
    pub fn micro() -> Self {
        Self::preset("micro", 4, 128, 4, 32, 32)
    }

    /// PDFactor-T (paper Table 1): 8 layers, width 256, 4 heads; planes 64², patch 4.
    pub fn tiny() -> Self {
        Self::preset("tiny", 8, 256, 4, 64, 64)
    }

    /// PDFactor-S: 8 layers, width 384, 6 heads.
    pub fn small() -> Self {
        Self::preset("small", 8, 384, 6, 64, 64)
    }

    /// PDFactor-B: 12 layers, width 512, 8 heads.
    pub fn base() -> Self {
        Self::preset("base", 12, 512, 8, 64, 64)
    }

    /// Preset by name: micro, tiny, small, base.
    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "micro" => Some(Self::micro()),
            "tiny" => Some(Self::tiny()),
            "small" => Some(Self::small()),
            "base" => Some(Self::base()),
            _ => None,
        }
    }

    pub fn head_dim(&self) -> usize {
        self.width / self.heads
    }

    /// Rotary dims per axis (even): `2·⌊head_dim/6⌋`; the remaining `head_dim − 3·r` dims of
    /// each head are not rotated.
    pub fn rope_axis_dims(&self) -> usize {
        2 * (self.head_dim() / 6)
    }

    /// Token grid of each plane: `[H', W', D']`.
    pub fn token_res(&self) -> [usize; 3] {
        self.plane_res.map(|r| r / self.patch)
    }

    /// Plane-token grids (rows, cols) in token order: HW, DH, WD.
    pub fn plane_token_grids(&self) -> [(usize, usize); 3] {
        let [h, w, d] = self.token_res();
        [(h, w), (d, h), (w, d)]
    }

    /// Number of plane tokens `N_v`.
    pub fn num_plane_tokens(&self) -> usize {
        self.plane_token_grids().iter().map(|(a, b)| a * b).sum()
    }

    /// Field grids (rows, cols) per plane: token grid × `field_upsample`.
    pub fn field_grids(&self) -> [(usize, usize); 3] {
        self.plane_token_grids().map(|(a, b)| (a * self.field_upsample, b * self.field_upsample))
    }

    /// Plane grids (rows, cols) of the projected point features: HW, DH, WD.
    pub fn plane_grids(&self) -> [(usize, usize); 3] {
        let [h, w, d] = self.plane_res;
        [(h, w), (d, h), (w, d)]
    }

    /// Checks the relations the network relies on.
    /// A lower bound of the parameter count, computed without allocating: the matrices of the
    /// transformer and denoiser blocks, the patch embedding, the field projection and the
    /// heads (`Params::zeros` has these and more). A weights file must hold at least this
    /// many f32 values before its config is allocated.
    pub fn min_weights(&self) -> u128 {
        let (w, dw, f) = (self.width as u128, self.denoiser_width as u128, self.field_dim as u128);
        let u = self.field_upsample as u128;
        let block = w * w * (10 + 2 * self.mlp_ratio as u128);
        self.depth as u128 * block
            + self.denoiser_blocks as u128 * 5 * dw * dw
            + self.point_dim as u128 * w * (self.patch as u128).pow(2)
            + w * u * u * f
            + 2 * f * f
    }

    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::Config(m));
        let nonzero = [
            ("depth", self.depth),
            ("width", self.width),
            ("heads", self.heads),
            ("mlp_ratio", self.mlp_ratio),
            ("patch", self.patch),
            ("point_dim", self.point_dim),
            ("field_upsample", self.field_upsample),
            ("field_dim", self.field_dim),
            ("denoiser_width", self.denoiser_width),
            ("max_lang_tokens", self.max_lang_tokens),
            ("lang_dim", self.lang_dim),
        ];
        for (name, v) in nonzero {
            if v == 0 {
                return bad(format!("{name} must be positive"));
            }
        }
        // Sanity limits, so that a corrupt config in a weights file cannot ask for terabytes.
        let limits = [
            ("depth", self.depth, 256),
            ("width", self.width, 8192),
            ("mlp_ratio", self.mlp_ratio, 16),
            ("patch", self.patch, 64),
            ("point_dim", self.point_dim, 4096),
            ("field_upsample", self.field_upsample, 64),
            ("field_dim", self.field_dim, 8192),
            ("denoiser_blocks", self.denoiser_blocks, 64),
            ("denoiser_width", self.denoiser_width, 8192),
            ("time_freq_dim", self.time_freq_dim, 8192),
            ("max_lang_tokens", self.max_lang_tokens, 4096),
            ("lang_dim", self.lang_dim, 8192),
            ("plane_res", self.plane_res.into_iter().max().unwrap_or(0), 1024),
        ];
        for (name, v, max) in limits {
            if v > max {
                return bad(format!("{name} = {v} exceeds the sanity limit {max}"));
            }
        }
        let field_cells: usize = self.field_grids().iter().map(|(r, c)| r * c).sum();
        if field_cells.saturating_mul(self.field_dim) > 1 << 30 {
            return bad(format!(
                "field of {field_cells} cells x {} channels is too large",
                self.field_dim
            ));
        }
        if !self.width.is_multiple_of(self.heads) {
            return bad(format!("width {} is not a multiple of heads {}", self.width, self.heads));
        }
        if self.head_dim() < 6 {
            return bad(format!("head dim {} too small for 3D RoPE (need >= 6)", self.head_dim()));
        }
        for (a, &r) in self.plane_res.iter().enumerate() {
            if r == 0 || r % self.patch != 0 {
                return bad(format!(
                    "plane_res[{a}] = {r} is not a positive multiple of patch {}",
                    self.patch
                ));
            }
        }
        if self.time_freq_dim == 0 || !self.time_freq_dim.is_multiple_of(2) {
            return bad(format!(
                "time_freq_dim must be even and positive, got {}",
                self.time_freq_dim
            ));
        }
        if !(self.rope_theta.is_finite() && self.rope_theta > 1.0) {
            return bad(format!("rope_theta must be > 1, got {}", self.rope_theta));
        }
        if !(self.ln_eps.is_finite() && self.ln_eps > 0.0) {
            return bad(format!("ln_eps must be > 0, got {}", self.ln_eps));
        }
        crate::core::diffusion::NoiseSchedule::new(&self.diffusion)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_round_trip_json() {
        for name in ["micro", "tiny", "small", "base"] {
            let c = ModelConfig::by_name(name).unwrap();
            c.validate().unwrap();
            let j = serde_json::to_string(&c).unwrap();
            let back: ModelConfig = serde_json::from_str(&j).unwrap();
            assert_eq!(back, c);
        }
        assert_eq!(ModelConfig::tiny().num_plane_tokens(), 768);
        assert_eq!(ModelConfig::tiny().rope_axis_dims(), 20);
        assert_eq!(ModelConfig::micro().num_plane_tokens(), 192);
        assert!(ModelConfig::by_name("huge").is_none());
    }

    #[test]
    fn validation_names_the_problem() {
        let mut c = ModelConfig::micro();
        c.plane_res = [32, 30, 32];
        assert!(c.validate().unwrap_err().to_string().contains("plane_res[1]"));
        let mut c = ModelConfig::micro();
        c.heads = 3;
        assert!(c.validate().unwrap_err().to_string().contains("multiple of heads"));
        let mut c = ModelConfig::micro();
        c.width = 1 << 20;
        assert!(c.validate().unwrap_err().to_string().contains("sanity limit"));
        let j = r#"{"name":"x","depth":1}"#;
        assert!(serde_json::from_str::<ModelConfig>(j).is_err());
    }
}
