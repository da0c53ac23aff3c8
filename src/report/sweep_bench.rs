//! The document of `aic bench --sweep` ([`SweepBenchReport`]): a sweep's
//! runs per second over the bus with so many plant processes beside the same
//! grid in process, where the CPU went, and one run through a router beside
//! the same run peer to peer; with what one sweep and one router round
//! measured ([`SweepMeasure`], [`RouterRound`]), which the progress lines
//! print. The bench fills them in (`crate::bench::sweep`).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// `aic bench --sweep --json`: everything sits under `sweep`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepBenchReport {
    pub sweep: SweepBench,
}

/// A sweep's runs per second over the bus with 1, 2 and 4 plant processes,
/// beside the same grid in process, and one lockstep run through a router
/// beside the same run peer to peer ([`crate::bench::sweep`]). The arrays
/// follow `plants`. Each figure is its median over the rounds
/// (`sweep_rounds` for the sweeps, `repeats` for the router), and each ratio
/// is taken within a round before its median.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepBench {
    /// Cores this process may use (`std::thread::available_parallelism`).
    pub cores: usize,
    /// Runs in the grid (the paper's: 50, all lockstep and unrecorded).
    pub runs: usize,
    /// Their steps in all.
    pub steps: u64,
    /// Runs at once over the bus (the sweep's `max_concurrent`).
    pub max_concurrent: usize,
    /// Runs each plant process takes at once (`aic plant --capacity`), per
    /// plant count: `max_concurrent` spread evenly.
    pub plant_capacity: Vec<usize>,
    pub sweep_rounds: usize,
    /// Plant processes, one count per sweep.
    pub plants: Vec<usize>,
    pub runs_per_s: Vec<f64>,
    pub steps_per_s: Vec<f64>,
    /// Each count's runs/s over the first count's (`runs_per_s[i] / runs_per_s[0]`).
    pub over_one: Vec<f64>,
    /// Each count's runs/s over the in-process runs/s: how far the bus is from
    /// what the cores do without it.
    pub over_in_process: Vec<f64>,
    /// Seconds each sweep took.
    pub wall_s: Vec<f64>,
    /// The same grid in this process, no bus (`aic table`'s executor), on
    /// `in_process_threads` threads.
    pub in_process_runs_per_s: f64,
    pub in_process_threads: usize,
    /// Where the CPU went; absent without Linux's `/proc`.
    pub profile: Option<SweepProfile>,
    /// Rounds of the router comparison.
    pub repeats: usize,
    /// Steps of its one lockstep run (SIMO at (0.8, 0.7)).
    pub lockstep_steps: u64,
    /// That run through a zenoh router: `aic router`, the plant and the
    /// controller its clients.
    pub router_steps_per_s: f64,
    /// The same run between a plant process and the controller as peers, linked directly.
    pub direct_steps_per_s: f64,
    pub router_over_direct: f64,
    /// Bare zenoh round trips between the same two processes through the
    /// router over directly, in the same rounds: the transport's own ratio,
    /// the bound of `router_over_direct`.
    pub pingpong_router_over_direct: f64,
    /// `router_over_direct / pingpong_router_over_direct` per round (median):
    /// 1 means the runs lose through the router just what zenoh itself does.
    pub router_over_direct_of_bound: f64,
    pub targets: SweepTargets,
}

/// The CPU time (user + system, from `/proc`) of each side over each sweep,
/// per plant count. The plant side is every plant process together; the
/// controller side is the bench process (the controller service, zenoh, the
/// sweep's threads).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepProfile {
    pub plant_cpu_s: Vec<f64>,
    /// Of `plant_cpu_s`, in the kernel.
    pub plant_sys_s: Vec<f64>,
    pub controller_cpu_s: Vec<f64>,
    /// Of `controller_cpu_s`, in the kernel.
    pub controller_sys_s: Vec<f64>,
    /// Both sides' CPU seconds per run.
    pub cpu_s_per_run: Vec<f64>,
    /// `cores / cpu_s_per_run`: the runs/s the cores would allow at that
    /// cost if the bench had all of them and kept them busy.
    pub cpu_bound_runs_per_s: Vec<f64>,
    /// Both sides' CPU over wall time × cores: 1 when every core was busy
    /// for the whole sweep.
    pub cpu_utilisation: Vec<f64>,
    /// CPU seconds per run of the in-process sweep: a run's own work.
    pub in_process_cpu_s_per_run: Option<f64>,
    /// The share of all the machine's core time anyone used over each sweep
    /// (this bench, other processes, a hypervisor's steal): beside
    /// `cpu_utilisation`, how much of the machine the bench had.
    pub machine_busy: Vec<f64>,
    /// The same over the in-process sweep.
    pub in_process_machine_busy: Option<f64>,
    /// The controller process's busiest thread (in the last round).
    pub controller_busiest: Vec<Option<ThreadLoad>>,
    /// The busiest thread of all plant processes (in the last round).
    pub plant_busiest: Vec<Option<ThreadLoad>>,
}

/// One thread's CPU over a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ThreadLoad {
    /// Its name (`/proc/…/task/…/stat`).
    pub name: String,
    pub cpu_s: f64,
    /// `cpu_s` over the sweep's wall time: near 1, that thread is the bound.
    pub busy: f64,
}

/// The targets of issue 12 the figures are read against.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepTargets {
    /// `router_over_direct` at least this.
    pub router_over_direct: f64,
    /// `over_one` of 2 plant processes at least this.
    pub two_plants_over_one: f64,
}

/// One sweep over the bus (or in process): how long it took and what CPU
/// each side spent.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepMeasure {
    pub wall_s: f64,
    /// This process: the controller service and the sweep's threads (in
    /// process: the runs themselves). `None` without `/proc`.
    pub controller_cpu: Option<CpuSpent>,
    /// Every plant process together; `None` in process or without `/proc`.
    pub plant_cpu: Option<CpuSpent>,
    /// The share of all the machine's core time that anyone used meanwhile
    /// (this bench, other processes, a hypervisor's steal); `None` without `/proc`.
    pub machine_busy: Option<f64>,
}

/// The CPU one side of a sweep spent over it, as `/proc` tells it.
#[derive(Debug, Clone, PartialEq)]
pub struct CpuSpent {
    /// User and system seconds.
    pub cpu_s: f64,
    /// Of `cpu_s`, in the kernel.
    pub sys_s: f64,
    /// The busiest thread alive over the whole sweep: its name and CPU seconds.
    pub busiest_thread: Option<(String, f64)>,
}

/// One round of the router comparison: steps/s of the same run both ways.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RouterRound {
    pub router_steps_per_s: f64,
    pub direct_steps_per_s: f64,
    /// Bare zenoh round trips per second between the same two processes,
    /// through the router and directly: the transport's own ratio, the
    /// bound of the runs'.
    pub router_pingpong_per_s: f64,
    pub direct_pingpong_per_s: f64,
}
