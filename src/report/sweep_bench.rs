//! The document of `aic bench --sweep` ([`SweepBenchReport`]): a sweep's
//! runs per second over the bus with so many plant processes, or with the
//! plant service in the controller's process, beside the same grid in
//! process; where the CPU went, how often threads woke, and what crossed the
//! bus per step; and one run through a router beside the same run peer to
//! peer; with what one sweep and one router round measured
//! ([`SweepMeasure`], [`RouterRound`]), which the progress lines print. The
//! bench fills them in (`crate::bench::sweep`).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::bus::messages::Side;
use crate::bus::traffic::{Direction, FrameKey, TrafficCounts};
use crate::cpu::ContextSwitches;

/// `aic bench --sweep --json`: everything sits under `sweep`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepBenchReport {
    pub sweep: SweepBench,
}

/// A sweep's runs per second over the bus with 1, 2 and 4 plant processes
/// and with the plant service in this process, beside the same grid in
/// process, and one lockstep run through a router beside the same run peer
/// to peer ([`crate::bench::sweep`]). The arrays follow `plants`. Each figure is its median over the rounds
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
    /// The same grid over the bus with the plant service in this process, on
    /// the controller service's zenoh session (as `aic up` runs them): the
    /// bus's code and its frames without a socket or a second process.
    pub one_process_runs_per_s: f64,
    /// What crossed the bus per step of each sweep over plant processes, per
    /// plant count ([`TrafficPerStep`]).
    pub traffic: Vec<Vec<TrafficPerStep>>,
    /// The same for the sweep in one process.
    pub one_process_traffic: Vec<TrafficPerStep>,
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

/// One key's messages and payload bytes per step of a sweep (over the
/// grid's steps in all), as one side counted them going one way; the median
/// over the rounds. A side counts `sent` once per put and `received` once
/// per sample one of its subscribers got: a frame the plants sent and the
/// controller received crossed between them (the same figure on both sides
/// means none was lost), and what a side put that nobody subscribes to (the
/// controller's telemetry, with no recorder) has its sender's count only.
/// A key a side neither put nor received is left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TrafficPerStep {
    pub key: FrameKey,
    /// Who counted: the plant services (all of them), or this process's
    /// controller service.
    pub side: Side,
    pub direction: Direction,
    pub messages_per_step: f64,
    /// Payload bytes (the JSON), without zenoh's framing.
    pub bytes_per_step: f64,
}

/// The CPU time (user + system, from `/proc`) of each side over each sweep,
/// per plant count. The plant side is every plant process together; the
/// controller side is the bench process (the controller service, zenoh, the
/// sweep's threads). Per step is over the grid's steps in all. Wake-ups
/// and preemptions are the voluntary and involuntary context switches of
/// the threads alive over the whole sweep (zenoh's, the runtime's: a thread
/// born during a sweep is not counted); each voluntary switch is a thread
/// that went to sleep and was woken again.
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
    /// CPU µs per step of the plant processes in user space…
    pub plant_user_us_per_step: Vec<f64>,
    /// …and in the kernel.
    pub plant_sys_us_per_step: Vec<f64>,
    pub controller_user_us_per_step: Vec<f64>,
    pub controller_sys_us_per_step: Vec<f64>,
    /// Voluntary context switches per step of the plant processes' threads.
    pub plant_wakeups_per_step: Vec<f64>,
    /// Involuntary ones: a thread's core taken by the scheduler.
    pub plant_preemptions_per_step: Vec<f64>,
    pub controller_wakeups_per_step: Vec<f64>,
    pub controller_preemptions_per_step: Vec<f64>,
    /// The sweep with the plant service in this process: this process's
    /// CPU seconds, both services and the sweep's threads…
    pub one_process_cpu_s: f64,
    /// …of it in the kernel…
    pub one_process_sys_s: f64,
    /// …per run…
    pub one_process_cpu_s_per_run: f64,
    /// …per step, in user space and in the kernel…
    pub one_process_user_us_per_step: f64,
    pub one_process_sys_us_per_step: f64,
    /// …its threads' wake-ups and preemptions per step…
    pub one_process_wakeups_per_step: f64,
    pub one_process_preemptions_per_step: f64,
    /// …over wall time × cores…
    pub one_process_cpu_utilisation: f64,
    /// …how busy the machine was…
    pub one_process_machine_busy: f64,
    /// …and its busiest thread (in the last round).
    pub one_process_busiest: Option<ThreadLoad>,
    /// CPU µs per step of the in-process sweep, in user space and in the
    /// kernel (its threads come and go: no wake-ups).
    pub in_process_user_us_per_step: Option<f64>,
    pub in_process_sys_us_per_step: Option<f64>,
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

/// One sweep over the bus (or in process): how long it took, what CPU each
/// side spent and what each put on the bus and received.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepMeasure {
    pub wall_s: f64,
    /// This process: the controller service and the sweep's threads (in
    /// process: the runs themselves; in one process: the plant service too).
    /// `None` without `/proc`.
    pub controller_cpu: Option<CpuSpent>,
    /// Every plant process together; `None` in process, in one process or
    /// without `/proc`.
    pub plant_cpu: Option<CpuSpent>,
    /// The share of all the machine's core time that anyone used meanwhile
    /// (this bench, other processes, a hypervisor's steal); `None` without `/proc`.
    pub machine_busy: Option<f64>,
    /// What each side counted on the runs' keys; `None` in process.
    pub traffic: Option<SweepTraffic>,
}

/// The traffic counts of one sweep over the bus, from before it to after.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweepTraffic {
    /// This process's controller service.
    pub controller: TrafficCounts,
    /// Every plant service together, from their load replies; `None` when
    /// one does not count (an older plant, the Python kit).
    pub plants: Option<TrafficCounts>,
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
    /// The context switches of the threads alive over the whole sweep.
    pub switches: Option<ContextSwitches>,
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
