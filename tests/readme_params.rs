//! The documented parameter tables are the ones the code declares: README.md has the node's
//! (`pdfactor params --markdown`), docs/bridge.md the bridge's (`... --bridge`). A parameter
//! added, renamed or re-documented without updating them fails here, and so does a shipped
//! config/*.yaml that no longer loads.

use pdfactor::logic::bridge::params::BridgeParams;
use pdfactor::logic::node::params::NodeParams;

fn readme() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).expect("README.md")
}

#[test]
fn readme_has_the_node_parameter_table() {
    let table = NodeParams::markdown_table();
    assert!(
        readme().contains(table.trim()),
        "README.md's node table differs from `pdfactor params --markdown`:\n{table}"
    );
}

#[test]
fn bridge_docs_have_the_bridge_parameter_table() {
    let table = BridgeParams::markdown_table();
    let docs = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/bridge.md"))
        .expect("docs/bridge.md");
    assert!(
        docs.contains(table.trim()),
        "docs/bridge.md's table differs from `pdfactor params --markdown --bridge`:\n{table}"
    );
}

/// Every shipped params file loads and validates (unknown keys and bad values are errors), so a
/// renamed parameter cannot leave a config behind.
#[test]
fn every_shipped_config_loads() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).expect("config/") {
        let path = entry.expect("entry").path();
        if path.extension().and_then(|e| e.to_str()) != Some("yaml") {
            continue;
        }
        let text = std::fs::read_to_string(&path).expect("readable");
        let ok = if text.contains("pdfactor_bridge:") {
            BridgeParams::load(&path, "pdfactor_bridge").map(|_| ())
        } else {
            NodeParams::load(&path, "pdfactor").map(|_| ())
        };
        assert!(ok.is_ok(), "{}: {}", path.display(), ok.unwrap_err());
        n += 1;
    }
    assert!(n >= 5, "{n} configs");
}
