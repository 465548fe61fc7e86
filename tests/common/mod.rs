//! What the replay integration tests share: config/test.yaml with the reach, step and collision
//! checks off (random-weight candidates land at the scene box's corners), one action per new
//! cloud at rest, and the skip rule for a machine without the text encoder.

use std::path::PathBuf;

use pdfactor::logic::node::params::NodeParams;

/// The parameters, or None (skipped) without the project venv's text encoder, unless
/// PDFACTOR_REQUIRE_TEXT_MODEL is set.
pub fn replay_params() -> Option<NodeParams> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut p =
        NodeParams::load(&root.join("config/test.yaml"), "pdfactor").expect("config/test.yaml");
    if pdfactor::core::text::default_minilm_dir().is_none_or(|d| !d.is_dir()) {
        if std::env::var_os("PDFACTOR_REQUIRE_TEXT_MODEL").is_some_and(|v| !v.is_empty()) {
            panic!("PDFACTOR_REQUIRE_TEXT_MODEL is set but no text encoder was found");
        }
        eprintln!("SKIPPED: no text encoder (scripts/setup.sh installs it)");
        return None;
    }
    p.safety_check_reach = false;
    p.safety_check_collision = false;
    p.safety_max_step_m = 10.0;
    p.safety_max_step_deg = 180.0;
    p.settle_time_s = 0.2;
    p.retry_s = 0.0;
    Some(p)
}
