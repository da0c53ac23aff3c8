//! `schemas/` is generated from the Rust types (`aic schemas`); this fails
//! when the checked-in files drift from the code.

use aic_cosim::bus::messages::schema_files;

#[test]
fn checked_in_schemas_match_the_code() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas");
    for (name, text) in schema_files() {
        let on_disk = std::fs::read_to_string(dir.join(&name))
            .unwrap_or_else(|_| panic!("schemas/{name} is missing: run `cargo run -- schemas`"));
        assert!(
            on_disk == text,
            "schemas/{name} drifted from the code: run `cargo run -- schemas`"
        );
    }
}
