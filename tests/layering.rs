//! The library's layers, checked on the source: each folder of `src/` may only use the layers
//! below it, and the DDS and file-format crates stay in their adapters.
//!
//! core → msgs → logic → adapters → the binary (`src/main.rs`). Within the core, the network
//! layers (`core/nn`) sit below both the model and the text encoders, and the text encoders
//! do not use the model.

use std::fs;
use std::path::{Path, PathBuf};

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let path = entry.expect("directory entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|x| x == "rs") {
            out.push(path);
        }
    }
}

/// Every line of the files under `src/<folder>` that names one of `forbidden`, comments aside.
fn uses(folder: &str, forbidden: &[&str]) -> Vec<String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src").join(folder);
    let mut files = Vec::new();
    rust_files(&root, &mut files);
    assert!(!files.is_empty(), "no Rust files under {}", root.display());
    let mut found = Vec::new();
    for f in files {
        let text = fs::read_to_string(&f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        for (n, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or_default();
            for word in forbidden {
                if code.contains(word) {
                    found.push(format!("{}:{}: {}", f.display(), n + 1, line.trim()));
                }
            }
        }
    }
    found
}

const DDS_AND_FILES: &[&str] = &["ros2_client", "rustdds", "mcap::", "rusqlite"];

#[test]
fn the_core_uses_no_layer_above_it_and_no_ros() {
    let above = ["crate::msgs", "crate::logic", "crate::adapters"];
    let found = uses("core", &[&above[..], DDS_AND_FILES].concat());
    assert!(found.is_empty(), "the core reaches up or into ROS:\n{}", found.join("\n"));
}

#[test]
fn the_layer_library_sits_below_model_and_text() {
    let found = uses("core/nn", &["crate::core::model", "crate::core::text", "super::super"]);
    assert!(found.is_empty(), "core/nn uses the model or the text encoders:\n{}", found.join("\n"));
    let found = uses("core/text", &["crate::core::model"]);
    assert!(found.is_empty(), "the text encoders use the model:\n{}", found.join("\n"));
}

#[test]
fn message_structs_know_no_dds_and_no_logic() {
    let found = uses("msgs", &[&["crate::logic", "crate::adapters"][..], DDS_AND_FILES].concat());
    assert!(found.is_empty(), "msgs reaches up or into DDS:\n{}", found.join("\n"));
}

#[test]
fn decision_logic_talks_no_dds_and_opens_no_bag() {
    let found = uses("logic", &[&["crate::adapters"][..], DDS_AND_FILES].concat());
    assert!(found.is_empty(), "logic reaches into the adapters:\n{}", found.join("\n"));
}

#[test]
fn only_the_ros_edge_uses_ros2_client() {
    let found: Vec<String> = uses("adapters", &["ros2_client", "rustdds"])
        .into_iter()
        .filter(|l| {
            !l.contains(&format!(
                "adapters{}ros{}",
                std::path::MAIN_SEPARATOR,
                std::path::MAIN_SEPARATOR
            ))
        })
        .collect();
    assert!(found.is_empty(), "ros2-client outside adapters/ros:\n{}", found.join("\n"));
}

#[test]
fn the_check_sees_a_violation() {
    // The ROS edge does use ros2-client: a scan that found nothing there would be blind.
    assert!(!uses("adapters/ros", &["ros2_client"]).is_empty());
    assert!(!uses("logic", &["crate::core"]).is_empty());
}
