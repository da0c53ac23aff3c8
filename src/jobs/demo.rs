//! `aic demo`'s flags and the options they make for [`crate::demo`], the job
//! that runs every scenario over the embedded bus.

use std::path::PathBuf;

use crate::demo::DemoOptions;

// `//`, not `///`: clap makes an argument struct's doc comment its command's help.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    #[arg(long, default_value_t = 0.8)]
    pub gamma_s: f64,
    #[arg(long, default_value_t = 0.7)]
    pub gamma_c: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where each run's recording goes (`{runs_dir}/{run}/recording.rrd`).
    #[arg(long, default_value = "runs")]
    pub runs_dir: PathBuf,
    /// Do not record.
    #[arg(long)]
    pub no_record: bool,
    #[arg(long)]
    pub json: bool,
}

impl DemoArgs {
    /// The demo's links, seed and recordings' folder (none with `--no-record`).
    pub fn options(&self) -> DemoOptions {
        DemoOptions {
            gamma_s: self.gamma_s,
            gamma_c: self.gamma_c,
            seed: self.seed,
            runs_dir: (!self.no_record).then(|| self.runs_dir.clone()),
        }
    }
}
