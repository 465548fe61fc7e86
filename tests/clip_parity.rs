//! Rust CLIP text encoder against an independent PyTorch reference, on random-weight models.
//!
//! The fixtures under `tests/fixtures/text/` (`clip_tiny/`, `clip_tiny_full_f16/`,
//! `clip_reference.safetensors`) are written by `scripts/clip_reference.py`, whose float64
//! reference forward was itself checked against `transformers`' `CLIPTextModel` on the same
//! directories (max abs diff recorded in the fixture metadata). No released CLIP weights were
//! available: this does not check OpenAI's checkpoints.

use std::path::{Path, PathBuf};

use pdfactor::core::text::clip_encoder::ClipTextEncoder;
use pdfactor::core::text::{
    detect_family, load_encoder, EncoderFamily, LanguageEncoder, TextError,
};
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

/// The issue asks for 1e-4; the reference is float64 and the Rust forward f32, and measured
/// diffs are ~2e-6, so a tighter bound is used: at 1e-4 a halved-subnormal bug in the f16
/// reader (3e-5 off) went through.
const TOL: f32 = 2e-5;
const DIRS: [&str; 2] = ["clip_tiny", "clip_tiny_full_f16"];

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/text")
}

fn f32s(st: &SafeTensors<'_>, name: &str) -> (Vec<usize>, Vec<f32>) {
    let t = st.tensor(name).unwrap_or_else(|e| panic!("fixture tensor {name}: {e}"));
    assert_eq!(t.dtype(), Dtype::F32, "{name}");
    let v =
        t.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    (t.shape().to_vec(), v)
}

fn ids(st: &SafeTensors<'_>, name: &str) -> Vec<u32> {
    let t = st.tensor(name).unwrap_or_else(|e| panic!("fixture tensor {name}: {e}"));
    assert_eq!(t.dtype(), Dtype::I32, "{name}");
    t.data().chunks_exact(4).map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as u32).collect()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn reference() -> Vec<u8> {
    let p = fixtures().join("clip_reference.safetensors");
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn clip_matches_torch_reference() {
    let bytes = reference();
    let st = SafeTensors::deserialize(&bytes).expect("fixture");
    let (_, meta) = SafeTensors::read_metadata(&bytes).expect("fixture metadata");
    let meta = meta.metadata().clone().expect("fixture metadata");
    let texts: Vec<String> = serde_json::from_str(&meta["instructions"]).expect("instructions");
    for name in DIRS {
        let dir = fixtures().join(name);
        assert_eq!(detect_family(&dir).unwrap(), EncoderFamily::ClipText);
        let mut enc = ClipTextEncoder::load(&dir).unwrap_or_else(|e| panic!("{name}: {e}"));
        let mut boxed = load_encoder(&dir).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(enc.dim(), 32);
        assert!(boxed.describe().contains("CLIP text model"), "{}", boxed.describe());
        let hf = meta.get(&format!("{name}.hf_max_abs_diff"));
        let mut worst = 0.0f32;
        for (i, text) in texts.iter().enumerate() {
            let want_ids = ids(&st, &format!("{name}.ids.{i}"));
            let got_ids = enc.tokenize(text).expect("tokenize");
            assert_eq!(got_ids, want_ids, "{name}: token ids of {text:?}");
            let f = enc.encode(text).expect("encode");
            let (shape, want) = f32s(&st, &format!("{name}.hidden.{i}"));
            assert_eq!(shape, vec![want_ids.len(), 32], "{name} {text:?}");
            assert_eq!((f.n_tokens, f.dim), (want_ids.len(), 32));
            let d = max_abs_diff(&f.data, &want);
            assert!(d < TOL, "{name}: {text:?}: max abs diff {d}");
            // The boxed encoder from the family detection gives the same features.
            assert_eq!(boxed.encode(text).expect("encode"), f);
            // Without the causal mask the reference differs well beyond the tolerance (at
            // every token but the last, which sees everything either way): the parity above
            // would catch a missing mask.
            if want_ids.len() > 2 {
                let (_, nomask) = f32s(&st, &format!("{name}.nomask.{i}"));
                let early = (want_ids.len() - 1) * 32;
                let dm = max_abs_diff(&nomask[..early], &want[..early]);
                assert!(dm > 1e-2, "{name}: {text:?}: mask changes only {dm}");
            }
            worst = worst.max(d);
        }
        eprintln!(
            "{name}: {} instructions, max abs diff Rust vs torch reference {worst:.2e} \
             (reference vs transformers CLIPTextModel: {})",
            texts.len(),
            hf.map_or("not recorded", String::as_str)
        );
        assert_eq!(enc.cached(), texts.len());
    }
}

#[test]
fn clip_tokenization_and_eos_cut() {
    let enc = ClipTextEncoder::load(&fixtures().join("clip_tiny")).unwrap();
    let eos = enc.config().eos_token_id as u32;
    let bos = eos - 1;
    let a = enc.tokenize("open the drawer").unwrap();
    assert_eq!((a[0], *a.last().unwrap()), (bos, eos));
    assert_eq!(a.len(), 5, "{a:?}");
    // Normalizer: case and whitespace do not matter.
    assert_eq!(enc.tokenize("  OPEN   the\tDrawer ").unwrap(), a);
    // Cut after the first end of text.
    let b = enc.tokenize("open the drawer <|endoftext|> and close").unwrap();
    assert_eq!(b, a);
    // Truncated to the 16 positions, end of text kept.
    let long = enc.tokenize(&"pick up the red block ".repeat(8)).unwrap();
    assert_eq!(long.len(), 16);
    assert_eq!((long[0], long[15]), (bos, eos));
}

/// Causality: the features of a prefix are the first rows of the features of the whole
/// sequence, and changing a later token changes no earlier feature (but does change its own).
#[test]
fn clip_later_tokens_change_no_earlier_feature() {
    for name in DIRS {
        let mut enc = ClipTextEncoder::load(&fixtures().join(name)).unwrap();
        let ids = enc.tokenize("slide the block to the target and pick up the red block").unwrap();
        let n = ids.len();
        assert!(n >= 10);
        let full = enc.forward_ids(&ids).unwrap();
        for k in 1..n {
            let pre = enc.forward_ids(&ids[..k]).unwrap();
            let d = max_abs_diff(&pre.data, &full.data[..k * 32]);
            assert!(d < 1e-5, "{name}: prefix {k}: {d}");
        }
        let mut changed = ids.clone();
        changed[n - 2] = ids[1];
        assert_ne!(changed[n - 2], ids[n - 2]);
        let g = enc.forward_ids(&changed).unwrap();
        let before = max_abs_diff(&g.data[..(n - 2) * 32], &full.data[..(n - 2) * 32]);
        assert!(before < 1e-5, "{name}: earlier rows changed by {before}");
        let at = max_abs_diff(&g.data[(n - 2) * 32..], &full.data[(n - 2) * 32..]);
        assert!(at > 1e-2, "{name}: the changed token's own row moved only {at}");
    }
}

/// Copies a fixture directory to a temp dir, optionally rewriting config.json and the tensors.
fn copy_dir(
    name: &str,
    config: impl FnOnce(&mut serde_json::Value),
    tensors: impl FnOnce(&mut Vec<(String, Dtype, Vec<usize>, Vec<u8>)>),
) -> tempfile::TempDir {
    let src = fixtures().join(name);
    let tmp = tempfile::tempdir().unwrap();
    std::fs::copy(src.join("tokenizer.json"), tmp.path().join("tokenizer.json")).unwrap();
    let mut cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(src.join("config.json")).unwrap()).unwrap();
    config(&mut cfg);
    std::fs::write(tmp.path().join("config.json"), cfg.to_string()).unwrap();
    let bytes = std::fs::read(src.join("model.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut list: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, t)| (n, t.dtype(), t.shape().to_vec(), t.data().to_vec()))
        .collect();
    tensors(&mut list);
    let views: Vec<(String, TensorView<'_>)> = list
        .iter()
        .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    std::fs::write(
        tmp.path().join("model.safetensors"),
        safetensors::serialize(views, None).unwrap(),
    )
    .unwrap();
    tmp
}

#[test]
fn clip_config_and_tensor_errors_are_clear() {
    // Unsupported activation.
    let d = copy_dir("clip_tiny", |c| c["hidden_act"] = "relu".into(), |_| {});
    let e = ClipTextEncoder::load(d.path()).unwrap_err();
    assert!(matches!(e, TextError::Config { .. }), "{e}");
    assert!(e.to_string().contains("hidden_act \"relu\""), "{e}");
    // A "clip" config without its text part.
    let d = copy_dir(
        "clip_tiny_full_f16",
        |c| {
            c.as_object_mut().unwrap().remove("text_config");
        },
        |_| {},
    );
    let e = load_encoder(d.path()).err().expect("load should fail");
    assert!(e.to_string().contains("text_config"), "{e}");
    // Heads that do not divide the width.
    let d = copy_dir("clip_tiny", |c| c["num_attention_heads"] = 5.into(), |_| {});
    let e = ClipTextEncoder::load(d.path()).unwrap_err();
    assert!(e.to_string().contains("num_attention_heads"), "{e}");
    // Missing tensor, named with its prefix.
    let gone = "text_model.encoder.layers.1.mlp.fc2.bias";
    let d = copy_dir("clip_tiny", |_| {}, |t| t.retain(|(n, ..)| n != gone));
    match ClipTextEncoder::load(d.path()).unwrap_err() {
        TextError::MissingTensor { tensor, .. } => assert_eq!(tensor, gone),
        other => panic!("expected MissingTensor, got {other}"),
    }
    // Wrong shape (a position table shorter than the config says).
    let d = copy_dir(
        "clip_tiny",
        |_| {},
        |t| {
            for (n, _, s, b) in t.iter_mut() {
                if n == "text_model.embeddings.position_embedding.weight" {
                    s[0] = 8;
                    b.truncate(8 * 32 * 4);
                }
            }
        },
    );
    let e = ClipTextEncoder::load(d.path()).unwrap_err();
    assert!(matches!(e, TextError::BadTensor { .. }), "{e}");
    assert!(
        e.to_string().contains("position_embedding") && e.to_string().contains("[8, 32]"),
        "{e}"
    );
    // Names without the `text_model.` prefix load and give the same features.
    let d = copy_dir(
        "clip_tiny",
        |_| {},
        |t| {
            for (n, ..) in t.iter_mut() {
                *n = n.trim_start_matches("text_model.").to_string();
            }
        },
    );
    let mut a = ClipTextEncoder::load(d.path()).unwrap();
    let mut b = ClipTextEncoder::load(&fixtures().join("clip_tiny")).unwrap();
    assert_eq!(
        a.encode("press the green button").unwrap(),
        b.encode("press the green button").unwrap()
    );
    // Empty instruction, out-of-vocabulary id, too many tokens.
    assert!(matches!(a.encode(" "), Err(TextError::Empty)));
    assert!(matches!(a.forward_ids(&[0, 100_000]), Err(TextError::Tokenizer(_))));
    assert!(matches!(a.forward_ids(&[0; 17]), Err(TextError::TooLong { tokens: 17, max: 16 })));
}
