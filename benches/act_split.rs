//! `cargo bench --bench act_split [-- PRESET]`: the prepare / encode / sample split of
//! `PdfactorPolicy::act` on the 20k-point organized synthetic cloud (medians of 15).

use pdfactor::core::cloud::SceneBounds;
use pdfactor::core::model::inspect::synthetic_cloud;
use pdfactor::core::model::{Model, ModelConfig, PdfactorPolicy, PolicyConfig};
use pdfactor::core::policy::{Observation, Policy, Proprioception};
use pdfactor::core::text::{LanguageEncoder, TextError, TokenFeatures};

/// Bench-only stand-in for the text encoder (fixed 16 tokens).
struct Tokens(usize);
impl LanguageEncoder for Tokens {
    fn dim(&self) -> usize {
        self.0
    }
    fn encode(&mut self, _: &str) -> Result<TokenFeatures, TextError> {
        Ok(TokenFeatures { n_tokens: 16, dim: self.0, data: vec![0.1; 16 * self.0] })
    }
    fn describe(&self) -> String {
        "bench tokens".into()
    }
}

fn main() {
    let name = std::env::args().skip(1).find(|a| a != "--bench").unwrap_or_else(|| "micro".into());
    let cfg = ModelConfig::by_name(&name).expect("preset");
    let bounds = SceneBounds::new([-0.3, -0.5, 0.6], [0.7, 0.5, 1.6]).unwrap();
    for organized in [true, false] {
        let mut cloud = synthetic_cloud(&bounds, 20_000);
        if !organized {
            cloud.grid = None;
        }
        let model = Model::random_dense(cfg.clone(), 0).unwrap();
        let mut p =
            PdfactorPolicy::new(model, Box::new(Tokens(cfg.lang_dim)), PolicyConfig::new(bounds))
                .unwrap();
        let pr = Proprioception {
            tcp_in_base: nalgebra::Isometry3::translation(0.2, 0.0, 1.1),
            gripper_open: 1.0,
        };
        let obs = Observation { cloud: &cloud, instruction: "x", proprio: &pr };
        p.act(&obs).unwrap();
        let mut rows: Vec<[f32; 4]> = (0..15)
            .map(|_| {
                let t = std::time::Instant::now();
                let a = p.act(&obs).unwrap();
                [
                    a.timing.prepare_ms,
                    a.timing.encode_ms,
                    a.timing.sample_ms,
                    t.elapsed().as_secs_f32() * 1e3,
                ]
            })
            .collect();
        rows.sort_by(|a, b| a[3].total_cmp(&b[3]));
        let m = rows[rows.len() / 2];
        println!(
            "{name} organized={organized}: prepare {:.2} ms, encode {:.2} ms, sample {:.2} ms, total {:.2} ms",
            m[0], m[1], m[2], m[3]
        );
    }
}
