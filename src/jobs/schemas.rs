//! `aic schemas`: the checked-in `schemas/` folder written afresh, so that a
//! drift between the types and the files shows as a diff.

use std::path::{Path, PathBuf};

use super::JobError;

/// Writes every file of `schemas/` into `out` (the bus messages and the run
/// spec, the REST API's OpenAPI document, and in `cli/` every `--json`
/// document of `aic`); returns their paths.
pub fn write_schemas(out: &Path) -> Result<Vec<PathBuf>, JobError> {
    let mut files = crate::bus::messages::schema_files();
    files.push(("openapi.json".into(), crate::api::openapi::document_text()));
    let cli = crate::report::schema_files().into_iter();
    files.extend(cli.map(|(name, text)| (format!("cli/{name}"), text)));
    let mut written = Vec::with_capacity(files.len());
    for (name, text) in files {
        let path = out.join(name);
        let dir = path.parent().unwrap_or(out);
        let write = std::fs::create_dir_all(dir).and_then(|()| std::fs::write(&path, text));
        write.map_err(|source| JobError::Write {
            path: path.clone(),
            source,
        })?;
        written.push(path);
    }
    Ok(written)
}
