//! `cargo bench --bench quick [-- PRESET... [--tokens N] [--inspect]]`: prints
//! `pdfactor::core::model::quick_bench` (the same numbers as `pdfactor bench --preset P`) for each
//! preset, and the inspect report with `--inspect`. Default presets: micro tiny.

use pdfactor::core::model::{inspect_report, quick_bench, ModelConfig};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let mut presets = Vec::new();
    let mut tokens = 16;
    let mut inspect = false;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--tokens" => tokens = it.next().and_then(|v| v.parse().ok()).unwrap_or(16),
            "--inspect" => inspect = true,
            p => presets.push(p.to_string()),
        }
    }
    if presets.is_empty() {
        presets = vec!["micro".into(), "tiny".into()];
    }
    for name in presets {
        let Some(cfg) = ModelConfig::by_name(&name) else {
            eprintln!("unknown preset {name}");
            continue;
        };
        if inspect {
            println!("{}", inspect_report(&cfg));
        }
        println!(
            "# preset {name}, {tokens} language tokens, {} rayon threads",
            rayon::current_num_threads()
        );
        match quick_bench(&cfg, tokens) {
            Ok(r) => {
                println!("{r}\nencoder_over_sgemm: {:.2}\n", r.encoder_gflops / r.sgemm_gflops)
            }
            Err(e) => eprintln!("bench failed: {e}"),
        }
    }
}
