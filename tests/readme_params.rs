//! The README's parameter tables are the ones the code declares (`pdfactor params --markdown
//! [--bridge]`): a parameter added, renamed or re-documented without updating the README fails here.

use pdfactor::bridge::params::BridgeParams;
use pdfactor::node::params::NodeParams;

fn readme() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).expect("README.md")
}

#[test]
fn readme_has_the_node_parameter_table() {
    let table = NodeParams::markdown_table();
    assert!(readme().contains(table.trim()), "README.md's node table differs from `pdfactor params --markdown`:\n{table}");
}

#[test]
fn readme_has_the_bridge_parameter_table() {
    let table = BridgeParams::markdown_table();
    assert!(readme().contains(table.trim()), "README.md's bridge table differs from `pdfactor params --markdown --bridge`:\n{table}");
}
