//! `aic bench`'s flags: which figures to measure (the controller in process,
//! the bus, or sweeps) and how often; the benches themselves are
//! [`crate::bench`].

// `//`, not `///`: clap makes an argument struct's doc comment its command's help.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Repetitions per figure, the median is reported (default 11 in process, 5 with --bus;
    /// with --sweep, the rounds of the router comparison, default 5).
    #[arg(long)]
    pub repeats: Option<usize>,
    /// Measure the bus instead: lockstep over two processes, zenoh ping-pong, 16 concurrent runs.
    #[arg(long)]
    pub bus: bool,
    /// Measure sweeps instead: the paper's 50-run sweep over the bus with 1, 2 and 4 plant
    /// processes beside the same grid in process, and one run through a router beside
    /// peer to peer.
    #[arg(long, conflicts_with = "bus")]
    pub sweep: bool,
    #[arg(long)]
    pub json: bool,
}
