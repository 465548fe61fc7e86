//! File-to-file forward pass for the PyTorch ⇄ Rust parity check.
//!
//! [`forward_from_files`] loads a weights file (the layout of `model::weights`) and a
//! safetensors file of inputs for **one observation**, runs the model's public forward pieces
//! (encoder → triplane field, field sampling, one denoiser step per row, heads) and writes every
//! output, plus the intermediates the public API exposes, to a safetensors file. The trainer's
//! test (`tests/train/test_parity.py`) runs the PyTorch model on the same inputs and compares.
//!
//! # Inputs (safetensors, little endian)
//!
//! | tensor | dtype | shape | meaning |
//! |---|---|---|---|
//! | `xyz_norm` | F32 | `[N, 3]` | points normalised to [-1, 1] by the scene bounds (as [`EncoderInput`]) |
//! | `rgb` | U8 | `[N, 3]` | colours 0..=255 |
//! | `grid_hw` | I64 or I32 | `[2]` | optional: organized image `(height, width)`; height > 1 selects the conv featurizer |
//! | `grid_pixel` | I64, I32 or U32 | `[N]` | with `grid_hw`: pixel index `row * width + col` of each point |
//! | `grid_tiles` | I64 or I32 | `[T, 3]` | optional, with `grid_hw`: the cameras' images `(row0, height, width)` stacked in the canvas (default: one image) |
//! | `lang` | F32 | `[n_lang, lang_dim]` | language token features (`n_lang` may exceed `max_lang_tokens`: the model keeps the first ones) |
//! | `proprio` | F32 | `[10]` | `[t_norm (3), rot6d (6), gripper_open (1)]` |
//! | `actions` | F32 | `[n, 9]` | noisy actions `a_t` (normalised translation + 6D rotation) |
//! | `timesteps` | I64 or I32 | `[n]` | integer training timestep of each action row, `0 ≤ t < train_steps` |
//! | `query_points` | F32 | `[m, 3]` | normalised points at which the field and the heads are read |
//! | `zoom` | F32 | `[4]` | optional: a second stage's view (`super::zoom`), centre (metres) and factor; the cloud and the proprioception above are then the first stage's, and the encoder sees them zoomed in |
//! | `scene_bounds` | F32 | `[2, 3]` | with `zoom`: the scene box (min, max) of the normalisation |
//!
//! # Outputs (all F32 unless noted)
//!
//! | tensor | shape | from |
//! |---|---|---|
//! | `point_feats` | `[N, point_dim]` | featurizer output (`EncoderWorkspace::featurize.feats` after `Model::encode`) |
//! | `planes.hw`, `planes.dh`, `planes.wd` | `[rows, cols, point_dim]` | `featurize::scatter_max` of those features (channels last) |
//! | `cond` | `[width]` | `proprio_embed.fc2(SiLU(proprio_embed.fc1(proprio)))` |
//! | `field.hw`, `field.dh`, `field.wd` | `[rows, cols, field_dim]` | the encoder output ([`Field`] planes, channels last) |
//! | `latents` | `[m, field_dim]` | `Field::sample_rows` at `query_points` |
//! | `action_latents` | `[n, field_dim]` | the latents at the actions' translations |
//! | `eps` | `[n, 9]` | `Model::denoise_eps` (rows grouped by timestep, one batched call per distinct t) |
//! | `open_logit`, `collision_logit` | `[m]` | `Model::head_logits` at `query_points` |
//! | `alphas_cumprod` | `[train_steps]` (F64) | the model's training noise schedule ᾱ_t |
//! | `zoom.xyz_norm`, `zoom.proprio` | `[N', 3]`, `[10]` | with `zoom`: the points and proprioception the encoder saw |

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::core::cloud::{Grid, GridTile, PointCloud, SceneBounds};
use crate::core::model::config::PROPRIO_DIM;
use crate::core::model::featurize::scatter_max;
use crate::core::model::network::{DenoiserWorkspace, EncoderInput, EncoderWorkspace, Model};
use crate::core::model::zoom::{check_zoom, ZoomView};
use crate::core::model::{Field, ModelError};
use crate::core::nn::layers::silu_inplace;
use crate::core::pose::ACTION_DIM;

fn input_err(m: impl Into<String>) -> ModelError {
    ModelError::Input(m.into())
}

fn tensor<'a>(st: &'a SafeTensors<'a>, name: &str) -> Result<TensorView<'a>, ModelError> {
    st.tensor(name).map_err(|_| input_err(format!("inputs lack tensor {name:?}")))
}

fn check_shape(name: &str, got: &[usize], want: &[Option<usize>]) -> Result<(), ModelError> {
    let ok =
        got.len() == want.len() && got.iter().zip(want).all(|(g, w)| w.is_none_or(|w| w == *g));
    if ok {
        Ok(())
    } else {
        let want: Vec<String> =
            want.iter().map(|w| w.map_or("_".to_string(), |v| v.to_string())).collect();
        Err(input_err(format!("tensor {name:?} has shape {got:?}, expected [{}]", want.join(", "))))
    }
}

fn f32s(
    st: &SafeTensors<'_>,
    name: &str,
    shape: &[Option<usize>],
) -> Result<(Vec<usize>, Vec<f32>), ModelError> {
    let t = tensor(st, name)?;
    if t.dtype() != Dtype::F32 {
        return Err(input_err(format!("tensor {name:?} has dtype {:?}, expected F32", t.dtype())));
    }
    check_shape(name, t.shape(), shape)?;
    let v: Vec<f32> =
        t.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(input_err(format!("tensor {name:?}: non-finite value at element {i}")));
    }
    Ok((t.shape().to_vec(), v))
}

/// Integer tensor (I64, I32 or U32) as i64.
fn ints(st: &SafeTensors<'_>, name: &str, shape: &[Option<usize>]) -> Result<Vec<i64>, ModelError> {
    let t = tensor(st, name)?;
    check_shape(name, t.shape(), shape)?;
    let d = t.data();
    Ok(match t.dtype() {
        Dtype::I64 => {
            d.chunks_exact(8).map(|b| i64::from_le_bytes(b.try_into().expect("8 bytes"))).collect()
        }
        Dtype::I32 => d
            .chunks_exact(4)
            .map(|b| i32::from_le_bytes(b.try_into().expect("4 bytes")) as i64)
            .collect(),
        Dtype::U32 => d
            .chunks_exact(4)
            .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")) as i64)
            .collect(),
        other => {
            return Err(input_err(format!(
                "tensor {name:?} has dtype {other:?}, expected I64, I32 or U32"
            )))
        }
    })
}

/// Outputs collected before serialisation: name → (dtype, shape, little-endian bytes).
#[derive(Default)]
struct Outputs(BTreeMap<String, (Dtype, Vec<usize>, Vec<u8>)>);

impl Outputs {
    fn f32(&mut self, name: &str, shape: Vec<usize>, v: &[f32]) {
        debug_assert_eq!(shape.iter().product::<usize>(), v.len(), "{name}");
        let bytes = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.0.insert(name.to_string(), (Dtype::F32, shape, bytes));
    }

    fn f64(&mut self, name: &str, shape: Vec<usize>, v: &[f64]) {
        let bytes = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.0.insert(name.to_string(), (Dtype::F64, shape, bytes));
    }

    fn write(&self, path: &Path) -> Result<(), ModelError> {
        let views = self
            .0
            .iter()
            .map(|(n, (dt, s, b))| {
                TensorView::new(*dt, s.clone(), b)
                    .map(|v| (n.clone(), v))
                    .map_err(|e| ModelError::Tensor { name: n.clone(), reason: e.to_string() })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let meta = HashMap::from([("format".to_string(), "pdfactor-forward-v1".to_string())]);
        let bytes = safetensors::serialize(views, Some(meta))
            .map_err(|e| ModelError::Format(e.to_string()))?;
        std::fs::write(path, bytes)
            .map_err(|e| ModelError::Io { path: path.display().to_string(), reason: e.to_string() })
    }
}

const PLANE_NAMES: [&str; 3] = ["hw", "dh", "wd"];

/// Loads `weights` and `inputs`, runs the forward pieces and writes every output to `out`
/// (tensor names in the module docs).
pub fn forward_from_files(weights: &Path, inputs: &Path, out: &Path) -> Result<(), ModelError> {
    let model = Model::load(weights)?;
    let bytes = std::fs::read(inputs).map_err(|e| ModelError::Io {
        path: inputs.display().to_string(),
        reason: e.to_string(),
    })?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| ModelError::Io {
        path: inputs.display().to_string(),
        reason: e.to_string(),
    })?;
    let outputs = forward_tensors(&model, &st)?;
    outputs.write(out)
}

fn forward_tensors(model: &Model, st: &SafeTensors<'_>) -> Result<Outputs, ModelError> {
    let cfg = model.config();
    let (xyz_shape, xyz_flat) = f32s(st, "xyz_norm", &[None, Some(3)])?;
    let n_points = xyz_shape[0];
    let xyz: Vec<[f32; 3]> = xyz_flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    let rgb_t = tensor(st, "rgb")?;
    if rgb_t.dtype() != Dtype::U8 {
        return Err(input_err(format!(
            "tensor \"rgb\" has dtype {:?}, expected U8",
            rgb_t.dtype()
        )));
    }
    check_shape("rgb", rgb_t.shape(), &[Some(n_points), Some(3)])?;
    let rgb: Vec<[u8; 3]> = rgb_t.data().chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();

    let names = st.names();
    let has = |n: &str| names.contains(&n);
    let grid = match (has("grid_hw"), has("grid_pixel")) {
        (false, false) => None,
        (true, true) => {
            let hw = ints(st, "grid_hw", &[Some(2)])?;
            let pix = ints(st, "grid_pixel", &[Some(n_points)])?;
            if hw.iter().any(|&v| v <= 0) {
                return Err(input_err(format!("grid_hw must be positive, got {hw:?}")));
            }
            let pixel = pix
                .iter()
                .map(|&p| {
                    u32::try_from(p)
                        .map_err(|_| input_err(format!("grid_pixel value {p} out of range")))
                })
                .collect::<Result<Vec<u32>, _>>()?;
            let (h, w) = (hw[0] as usize, hw[1] as usize);
            let mut grid = Grid::single(h, w, pixel);
            if has("grid_tiles") {
                let t = ints(st, "grid_tiles", &[None, Some(3)])?;
                if t.iter().any(|&v| v < 0) {
                    return Err(input_err(format!("grid_tiles must be >= 0, got {t:?}")));
                }
                grid.tiles = t
                    .chunks_exact(3)
                    .map(|r| GridTile {
                        row0: r[0] as usize,
                        height: r[1] as usize,
                        width: r[2] as usize,
                    })
                    .collect();
            }
            Some(grid)
        }
        _ => return Err(input_err("grid_hw and grid_pixel go together")),
    };
    if grid.is_none() && has("grid_tiles") {
        return Err(input_err("grid_tiles needs grid_hw and grid_pixel"));
    };

    let (lang_shape, lang) = f32s(st, "lang", &[None, Some(cfg.lang_dim)])?;
    let n_lang = lang_shape[0];
    let (_, proprio_v) = f32s(st, "proprio", &[Some(PROPRIO_DIM)])?;
    let mut proprio = [0.0f32; PROPRIO_DIM];
    proprio.copy_from_slice(&proprio_v);
    let (act_shape, actions) = f32s(st, "actions", &[None, Some(ACTION_DIM)])?;
    let n_act = act_shape[0];
    let timesteps = ints(st, "timesteps", &[Some(n_act)])?;
    let t_max = model.schedule().train_steps() as i64;
    if let Some(bad) = timesteps.iter().find(|&&t| t < 0 || t >= t_max) {
        return Err(input_err(format!("timestep {bad} outside 0..{t_max}")));
    }
    let (q_shape, queries) = f32s(st, "query_points", &[None, Some(3)])?;
    let n_q = q_shape[0];

    let mut outs = Outputs::default();
    let (xyz, rgb, grid, proprio) = if has("zoom") {
        let (_, z) = f32s(st, "zoom", &[Some(4)])?;
        let (_, sb) = f32s(st, "scene_bounds", &[Some(2), Some(3)])?;
        let bounds = SceneBounds::new([sb[0], sb[1], sb[2]], [sb[3], sb[4], sb[5]])?;
        let view = ZoomView::new(&bounds, [z[0], z[1], z[2]], check_zoom(z[3])?);
        let cloud = PointCloud {
            xyz: xyz.iter().map(|p| bounds.denormalize(*p)).collect(),
            rgb,
            grid,
            frame_id: String::new(),
            stamp_ns: 0,
        };
        let seen = view.view_cloud(&cloud.crop(&bounds), &bounds);
        let tcp = bounds.denormalize([proprio[0], proprio[1], proprio[2]]);
        let mut zoomed = proprio;
        zoomed[..3].copy_from_slice(&bounds.normalize(view.to_view(tcp)));
        let xyz: Vec<[f32; 3]> = seen.xyz.iter().map(|p| bounds.normalize(*p)).collect();
        outs.f32("zoom.xyz_norm", vec![xyz.len(), 3], xyz.as_flattened());
        outs.f32("zoom.proprio", vec![PROPRIO_DIM], &zoomed);
        (xyz, seen.rgb, seen.grid, zoomed)
    } else {
        (xyz, rgb, grid, proprio)
    };
    let n_points = xyz.len();

    // Encoder: cloud + instruction + proprioception → field.
    let input = EncoderInput {
        xyz_norm: &xyz,
        rgb: &rgb,
        grid: grid.as_ref(),
        lang: &lang,
        n_lang,
        proprio,
    };
    let mut ws = EncoderWorkspace::new(cfg);
    let mut field = Field::new(cfg);
    model.encode(&input, &mut ws, &mut field)?;
    let c = cfg.point_dim;
    outs.f32("point_feats", vec![n_points, c], &ws.featurize.feats[..n_points * c]);
    let mut planes = [Vec::new(), Vec::new(), Vec::new()];
    scatter_max(&xyz, &ws.featurize.feats[..n_points * c], c, cfg.plane_res, &mut planes);
    for (k, (rows, cols)) in cfg.plane_grids().into_iter().enumerate() {
        outs.f32(&format!("planes.{}", PLANE_NAMES[k]), vec![rows, cols, c], &planes[k]);
    }
    let p = model.params();
    let mut hidden = vec![0.0f32; cfg.width];
    let mut cond = vec![0.0f32; cfg.width];
    p.proprio_fc1.forward(&proprio, 1, &mut hidden);
    silu_inplace(&mut hidden);
    p.proprio_fc2.forward(&hidden, 1, &mut cond);
    outs.f32("cond", vec![cfg.width], &cond);
    for (k, &(rows, cols)) in field.grids.iter().enumerate() {
        outs.f32(
            &format!("field.{}", PLANE_NAMES[k]),
            vec![rows, cols, field.dim],
            &field.planes[k],
        );
    }

    // Field sampling.
    let f = cfg.field_dim;
    let mut lat = vec![0.0f32; n_q * f];
    field.sample_rows(&queries, 3, n_q, &mut lat);
    outs.f32("latents", vec![n_q, f], &lat);
    let mut alat = vec![0.0f32; n_act * f];
    field.sample_rows(&actions, ACTION_DIM, n_act, &mut alat);
    outs.f32("action_latents", vec![n_act, f], &alat);

    // One denoiser step: one batched call per distinct timestep.
    let mut dws = DenoiserWorkspace::new(cfg, n_act.max(n_q).max(1));
    let mut eps = vec![0.0f32; n_act * ACTION_DIM];
    let mut groups: BTreeMap<i64, Vec<usize>> = BTreeMap::new();
    for (i, &t) in timesteps.iter().enumerate() {
        groups.entry(t).or_default().push(i);
    }
    for (t, rows) in groups {
        let x: Vec<f32> = rows
            .iter()
            .flat_map(|&i| actions[i * ACTION_DIM..(i + 1) * ACTION_DIM].iter().copied())
            .collect();
        let mut e = vec![0.0f32; rows.len() * ACTION_DIM];
        model.denoise_eps(&field, &x, rows.len(), t as usize, &mut dws, &mut e);
        for (r, &i) in rows.iter().enumerate() {
            eps[i * ACTION_DIM..(i + 1) * ACTION_DIM]
                .copy_from_slice(&e[r * ACTION_DIM..(r + 1) * ACTION_DIM]);
        }
    }
    outs.f32("eps", vec![n_act, ACTION_DIM], &eps);

    // Heads.
    let mut open = vec![0.0f32; n_q];
    let mut coll = vec![0.0f32; n_q];
    model.head_logits(&field, &queries, 3, n_q, &mut dws, &mut open, &mut coll);
    outs.f32("open_logit", vec![n_q], &open);
    outs.f32("collision_logit", vec![n_q], &coll);

    let sched = model.schedule();
    let ab: Vec<f64> = (0..sched.train_steps()).map(|t| sched.alpha_bar(t as isize)).collect();
    outs.f64("alphas_cumprod", vec![ab.len()], &ab);
    Ok(outs)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::model::ModelConfig;

    fn tiny_cfg() -> ModelConfig {
        let mut c = ModelConfig::micro();
        c.name = "nano".into();
        c.depth = 1;
        c.width = 24;
        c.heads = 2;
        c.plane_res = [8, 8, 8];
        c.patch = 4;
        c.point_dim = 8;
        c.field_upsample = 2;
        c.field_dim = 8;
        c.denoiser_blocks = 1;
        c.denoiser_width = 16;
        c.time_freq_dim = 8;
        c.max_lang_tokens = 4;
        c.lang_dim = 6;
        c
    }

    fn put(
        m: &mut BTreeMap<String, (Dtype, Vec<usize>, Vec<u8>)>,
        name: &str,
        dt: Dtype,
        shape: Vec<usize>,
        bytes: Vec<u8>,
    ) {
        m.insert(name.to_string(), (dt, shape, bytes));
    }

    fn f32b(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    #[test]
    fn writes_outputs_that_agree_with_the_model_api_and_rejects_bad_inputs() {
        let cfg = tiny_cfg();
        let dir = tempfile::tempdir().unwrap();
        let wpath = dir.path().join("w.safetensors");
        let model = Model::random_dense(cfg.clone(), 7).unwrap();
        model.save(&wpath).unwrap();
        let n = 20;
        let xyz: Vec<f32> = (0..n * 3).map(|i| ((i * 37 % 19) as f32 / 9.5) - 1.0).collect();
        let rgb: Vec<u8> = (0..n * 3).map(|i| (i * 53 % 256) as u8).collect();
        let lang: Vec<f32> = (0..5 * 6).map(|i| (i as f32 * 0.1).sin()).collect();
        let actions: Vec<f32> = (0..3 * 9).map(|i| (i as f32 * 0.3).cos() * 0.8).collect();
        let queries: Vec<f32> = vec![0.1, -0.2, 0.3, 0.9, 0.9, -0.9];
        let mut m = BTreeMap::new();
        put(&mut m, "xyz_norm", Dtype::F32, vec![n, 3], f32b(&xyz));
        put(&mut m, "rgb", Dtype::U8, vec![n, 3], rgb.clone());
        put(&mut m, "lang", Dtype::F32, vec![5, 6], f32b(&lang));
        put(&mut m, "proprio", Dtype::F32, vec![10], f32b(&[0.1; 10]));
        put(&mut m, "actions", Dtype::F32, vec![3, 9], f32b(&actions));
        put(
            &mut m,
            "timesteps",
            Dtype::I64,
            vec![3],
            [5i64, 17, 5].iter().flat_map(|t| t.to_le_bytes()).collect(),
        );
        put(&mut m, "query_points", Dtype::F32, vec![2, 3], f32b(&queries));
        let ipath = dir.path().join("in.safetensors");
        Outputs(m.clone()).write(&ipath).unwrap();
        let opath = dir.path().join("out.safetensors");
        forward_from_files(&wpath, &ipath, &opath).unwrap();
        let ob = std::fs::read(&opath).unwrap();
        let o = SafeTensors::deserialize(&ob).unwrap();
        let get = |name: &str| -> Vec<f32> {
            o.tensor(name)
                .unwrap()
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect()
        };
        // The same numbers straight from the API.
        let pts: Vec<[f32; 3]> = xyz.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let cols: Vec<[u8; 3]> = rgb.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let input = EncoderInput {
            xyz_norm: &pts,
            rgb: &cols,
            grid: None,
            lang: &lang,
            n_lang: 5,
            proprio: [0.1; 10],
        };
        let mut ws = EncoderWorkspace::new(&cfg);
        let mut field = Field::new(&cfg);
        model.encode(&input, &mut ws, &mut field).unwrap();
        assert_eq!(get("field.dh"), field.planes[1]);
        let mut dws = DenoiserWorkspace::new(&cfg, 1);
        let mut e = vec![0.0; 9];
        model.denoise_eps(&field, &actions[9..18], 1, 17, &mut dws, &mut e);
        let eps = get("eps");
        for j in 0..9 {
            assert!((eps[9 + j] - e[j]).abs() < 1e-6);
        }
        model.denoise_eps(&field, &actions[18..27], 1, 5, &mut dws, &mut e);
        for j in 0..9 {
            assert!((eps[18 + j] - e[j]).abs() < 1e-6);
        }
        let mut open = vec![0.0; 2];
        let mut coll = vec![0.0; 2];
        model.head_logits(&field, &queries, 3, 2, &mut dws, &mut open, &mut coll);
        assert_eq!(get("open_logit"), open);
        assert_eq!(get("collision_logit"), coll);
        assert_eq!(o.tensor("alphas_cumprod").unwrap().shape(), &[cfg.diffusion.train_steps]);

        // Bad inputs name the tensor.
        let mut bad = m.clone();
        put(
            &mut bad,
            "timesteps",
            Dtype::I64,
            vec![3],
            [5i64, 100, 5].iter().flat_map(|t| t.to_le_bytes()).collect(),
        );
        Outputs(bad).write(&ipath).unwrap();
        let err = forward_from_files(&wpath, &ipath, &opath).unwrap_err().to_string();
        assert!(err.contains("timestep 100"), "{err}");
        let mut bad = m.clone();
        put(&mut bad, "lang", Dtype::F32, vec![5, 5], f32b(&lang[..25]));
        Outputs(bad).write(&ipath).unwrap();
        let err = forward_from_files(&wpath, &ipath, &opath).unwrap_err().to_string();
        assert!(err.contains("\"lang\"") && err.contains("[5, 5]"), "{err}");
        let mut bad = m;
        bad.remove("proprio");
        Outputs(bad).write(&ipath).unwrap();
        let err = forward_from_files(&wpath, &ipath, &opath).unwrap_err().to_string();
        assert!(err.contains("proprio"), "{err}");
    }
}
