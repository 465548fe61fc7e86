//! Test driver of the PyTorch ⇄ Rust parity check (`tests/train/test_parity.py`).
//!
//! ```text
//! pdfactor_forward forward --weights W --inputs I --out O   # model::forward_io::forward_from_files
//! pdfactor_forward preset NAME                              # the preset's ModelConfig as JSON
//! pdfactor_forward specs CONFIG_JSON                        # [[name, shape], ...] the config implies
//! ```
//! Built by `cargo build --release --example pdfactor_forward` (and by `cargo test --release`).

use std::path::PathBuf;
use std::process::ExitCode;

use pdfactor::core::model::forward_io::forward_from_files;
use pdfactor::core::model::{ModelConfig, Params};

fn usage() -> ExitCode {
    eprintln!("usage: pdfactor_forward forward --weights W --inputs I --out O | preset NAME | specs CONFIG_JSON");
    ExitCode::from(2)
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("forward") => {
            let (mut w, mut i, mut o) = (None, None, None);
            let mut it = args[1..].iter();
            while let Some(a) = it.next() {
                let slot = match a.as_str() {
                    "--weights" => &mut w,
                    "--inputs" => &mut i,
                    "--out" => &mut o,
                    _ => return usage(),
                };
                *slot = it.next().map(PathBuf::from);
            }
            let (Some(w), Some(i), Some(o)) = (w, i, o) else {
                return usage();
            };
            match forward_from_files(&w, &i, &o) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Some("preset") if args.len() == 2 => match ModelConfig::by_name(&args[1]) {
            Some(c) => {
                println!("{}", serde_json::to_string(&c).expect("config serialises"));
                ExitCode::SUCCESS
            }
            None => {
                eprintln!("error: unknown preset {:?}", args[1]);
                ExitCode::FAILURE
            }
        },
        Some("specs") if args.len() == 2 => {
            let cfg: ModelConfig = match serde_json::from_str(&args[1])
                .map_err(|e| e.to_string())
                .and_then(|c: ModelConfig| {
                    c.validate().map_err(|e| e.to_string())?;
                    Ok(c)
                }) {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("error: config: {e}");
                    return ExitCode::FAILURE;
                }
            };
            let specs = Params::tensor_specs(&cfg);
            println!("{}", serde_json::to_string(&specs).expect("specs serialise"));
            ExitCode::SUCCESS
        }
        _ => usage(),
    }
}
