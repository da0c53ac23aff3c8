//! The jobs behind `aic`'s commands, each beside the clap arguments that
//! configure it, so that the binary is parse, dispatch and printing only
//! (DESIGN §8): an in-process run with its CSV and recording ([`simulate`]),
//! the services, the REST API on an address, a batch of spec files run over
//! the bus and a bare zenoh router ([`serve`]), the grids' thread counts
//! ([`grids`]), the demo's and the bench's arguments, and the schema files
//! ([`schemas`]). Each job returns a typed result or a [`JobError`] that names
//! what failed, its cause as the error's source.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use crate::bus::controller::StartError;
use crate::bus::BusError;
use crate::record::RecordError;
use crate::scenario::{RunSpec, SpecError};
use crate::sim::SimError;
use crate::table::TableError;

pub mod bench;
pub mod demo;
pub mod grids;
pub mod schemas;
pub mod serve;
pub mod simulate;

pub use bench::BenchArgs;
pub use demo::DemoArgs;
pub use grids::{run_network, run_table, CompareArgs, FamilyArgs, SuiteArgs, TableArgs};
pub use schemas::write_schemas;
pub use serve::{
    run_plant, run_router, run_spec_files, serve_controller, serve_rest, BusArgs, ControllerArgs,
    ModelSet, PlantArgs, RestAccessArgs, RouterArgs, UpArgs,
};
pub use simulate::{run_simulate, SimulateArgs, SimulateJob, SimulateOutcome};

#[derive(Debug, thiserror::Error)]
pub enum JobError {
    #[error("reading {}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("parsing the run spec {}", path.display())]
    ParseSpec {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("parsing --controller")]
    ParseController(#[source] serde_json::Error),
    #[error("invalid run spec")]
    Spec(#[source] SpecError),
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("{what} the recording {}", path.display())]
    Record {
        what: &'static str,
        path: PathBuf,
        // Boxed: rerun's errors are large, and every job returns this type.
        source: Box<RecordError>,
    },
    #[error("writing {}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("binding the REST API to {addr}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("serving the REST API")]
    Serve(#[source] std::io::Error),
    #[error(transparent)]
    Tokens(#[from] crate::api::auth::TokensError),
    #[error("{} exists: a tokens file is never overwritten (remove it, or give another --out)", .0.display())]
    TokensExist(PathBuf),
    #[error("--read and --operate ask for no token at all")]
    NoTokens,
    #[error("drawing random tokens from the operating system: {0}")]
    Random(String),
    #[error(
        "the REST API on {0} would answer anyone who reaches it: give --tokens FILE \
         (lines `read TOKEN` / `operate TOKEN`), or --insecure to serve it open anyway \
         (a loopback address needs neither)"
    )]
    OpenRest(SocketAddr),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Start(#[from] StartError),
    #[error("no plant service appeared within {0} s")]
    NoPlant(f64),
    #[error("--threads must be ≥ 1")]
    NoThreads,
    #[error(transparent)]
    Table(#[from] TableError),
    #[error("--rule: {0}")]
    Rule(String),
    #[error("the network table's grid")]
    Grid(#[source] crate::error::FieldError),
}

/// Resolves on Ctrl-C, the services' shutdown signal; at once if the signal
/// cannot be watched, so that a service never outlives its last way to stop.
pub async fn ctrl_c() {
    let _ = tokio::signal::ctrl_c().await;
}

/// Logs to stderr; `RUST_LOG` overrides `default` (zenoh's own logs stay at
/// warn). A second call keeps the first's.
pub fn init_logging(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(format!("{default},zenoh=warn")));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

/// `aic tokens`: a new tokens file at `out` with `read` and `operate` fresh
/// tokens, readable by its owner only; an existing file is kept as it is.
pub fn write_tokens(out: &Path, read: usize, operate: usize) -> Result<(), JobError> {
    if read + operate == 0 {
        return Err(JobError::NoTokens);
    }
    let text = crate::api::auth::fresh_tokens_file(read, operate)
        .map_err(|e| JobError::Random(e.to_string()))?;
    let write = |path: &Path| -> std::io::Result<()> {
        let mut options = std::fs::OpenOptions::new();
        options.write(true).create_new(true);
        #[cfg(unix)]
        std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
        let mut file = options.open(path)?;
        std::io::Write::write_all(&mut file, text.as_bytes())?;
        file.sync_all()
    };
    // Whole or not at all: written beside it, then linked into place (which,
    // unlike a rename, fails on a file already there: it is kept).
    let partial = out.with_extension(format!("partial-{}", std::process::id()));
    let placed = write(&partial).and_then(|()| std::fs::hard_link(&partial, out));
    let _ = std::fs::remove_file(&partial);
    placed.map_err(|source| match source.kind() {
        std::io::ErrorKind::AlreadyExists => JobError::TokensExist(out.to_path_buf()),
        _ => JobError::Write {
            path: out.to_path_buf(),
            source,
        },
    })
}

/// A [`RunSpec`] from a JSON file.
pub fn read_spec(path: &Path) -> Result<RunSpec, JobError> {
    let text = std::fs::read_to_string(path).map_err(|source| JobError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|source| JobError::ParseSpec {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tokens_file_is_written_whole_for_its_owner_and_never_overwritten() {
        let dir = std::env::temp_dir().join(format!("aic-tokens-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let out = dir.join("lab.tokens");
        let _ = std::fs::remove_file(&out);
        write_tokens(&out, 1, 2).unwrap();
        let tokens = crate::api::auth::Tokens::load(&out).unwrap();
        assert_eq!(tokens.counts(), (1, 2));
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&out).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600, "{mode:o}");
        }
        let before = std::fs::read(&out).unwrap();
        let again = write_tokens(&out, 1, 0).unwrap_err().to_string();
        assert!(again.contains("never overwritten"), "{again}");
        assert_eq!(std::fs::read(&out).unwrap(), before, "kept as it was");
        assert!(matches!(
            write_tokens(&dir.join("none"), 0, 0),
            Err(JobError::NoTokens)
        ));
        let left: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(
            left,
            [std::ffi::OsString::from("lab.tokens")],
            "no partial file left"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
