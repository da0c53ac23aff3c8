//! `schemas/` is generated from the Rust types (`aic schemas`); this fails
//! when the checked-in files drift from the code: a schema that changed, one
//! that is missing, and in `schemas/cli/` one that no document has any more.

use std::collections::BTreeSet;
use std::path::Path;

/// Every generated file is in `dir` as generated, and every `*.schema.json`
/// there is one of them.
fn check_dir(dir: &str, files: Vec<(String, String)>) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join(dir);
    for (name, text) in &files {
        let on_disk = std::fs::read_to_string(root.join(name))
            .unwrap_or_else(|_| panic!("{dir}/{name} is missing: run `cargo run -- schemas`"));
        assert!(
            &on_disk == text,
            "{dir}/{name} drifted from the code: run `cargo run -- schemas`"
        );
    }
    let generated: BTreeSet<&str> = files.iter().map(|(name, _)| name.as_str()).collect();
    for entry in std::fs::read_dir(&root).expect("the schemas folder exists") {
        let name = entry.unwrap().file_name().to_string_lossy().into_owned();
        assert!(
            !name.ends_with(".schema.json") || generated.contains(name.as_str()),
            "{dir}/{name} is no type's schema any more: delete it"
        );
    }
}

#[test]
fn checked_in_schemas_match_the_code() {
    check_dir("schemas", aic_cosim::bus::messages::schema_files());
}

#[test]
fn checked_in_cli_schemas_match_the_code() {
    check_dir("schemas/cli", aic_cosim::report::schema_files());
}
