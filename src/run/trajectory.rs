//! What a run records step by step, on whichever side it runs: the plant
//! side's per-step record ([`TruthView`]), every step's signals
//! ([`Trajectory`]), the metrics of a run ([`RunMetrics`]) and what its links
//! did ([`LinksStats`]). The in-process loop, the bus services, the recorder
//! and a run's report all speak these.

use serde::{Deserialize, Serialize};

use crate::link::LinkStats;
use crate::metrics::{alignment, MetricsKind, TrackingMetrics, VsmCase};
use crate::plants::PlantModel;

/// What a run's two links did ([`LinkStats`] each).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct LinksStats {
    pub sensor: LinkStats,
    pub actuator: LinkStats,
}

/// What the plant side knows of one step after applying its command: the
/// one per-step record of the plant side. The in-process loop, the plant
/// service (as a `truth` frame, [`crate::bus::messages::TruthFrame`]), the
/// controller service's observers and the recorder all pass this view.
#[derive(Debug, Clone, Copy)]
pub struct TruthView<'a> {
    pub step: u64,
    pub t_s: f64,
    /// The state at `t_s`, before the command acted.
    pub x: &'a [f64],
    /// The reference at `t_s`.
    pub x_d: &'a [f64],
    pub u_applied: &'a [f64],
    /// No fresh sample reached the controller this step.
    pub sensor_dropped: bool,
    /// No fresh command reached the plant this step (it applied zero).
    pub actuator_dropped: bool,
    /// The command did not arrive at all (lockstep timeout, real-time deadline).
    pub command_missing: bool,
    /// True input matrix `g(t, x)`, row-major `n_x × n_u`, for identifier alignment.
    pub g: &'a [f64],
    /// The sensor link's loss stage dropped this step's sample (with delay
    /// this differs from `sensor_dropped`: a sample may arrive later, and a
    /// step may get none because none is due).
    pub sensor_lost: bool,
    /// The actuator link's loss stage dropped this step's command.
    pub actuator_lost: bool,
    /// How many steps the sample delivered this step travelled (0 when none).
    pub sensor_delay_steps: u64,
    /// How many steps the command applied this step travelled (0 when none).
    pub actuator_delay_steps: u64,
}

/// Every step's signals, row-major per step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trajectory {
    pub n_x: usize,
    pub n_u: usize,
    pub t_s: Vec<f64>,
    /// The plant state at `t_s[k]`.
    pub x: Vec<f64>,
    /// The reference at `t_s[k]`.
    pub x_d: Vec<f64>,
    /// The command the controller computed.
    pub u: Vec<f64>,
    /// The command the plant applied (zero after an actuator drop).
    pub u_applied: Vec<f64>,
    pub sensor_dropped: Vec<bool>,
    pub actuator_dropped: Vec<bool>,
    /// The identifier's `ĝ` (row-major `n_x × n_u` per step); empty in open loop.
    pub g_hat: Vec<f64>,
    /// The true `g`.
    pub g: Vec<f64>,
}

impl Trajectory {
    pub fn with_capacity(n_x: usize, n_u: usize, steps: usize) -> Self {
        Self {
            n_x,
            n_u,
            t_s: Vec::with_capacity(steps),
            x: Vec::with_capacity(steps * n_x),
            x_d: Vec::with_capacity(steps * n_x),
            u: Vec::with_capacity(steps * n_u),
            u_applied: Vec::with_capacity(steps * n_u),
            sensor_dropped: Vec::with_capacity(steps),
            actuator_dropped: Vec::with_capacity(steps),
            g_hat: Vec::with_capacity(steps * n_x * n_u),
            g: Vec::with_capacity(steps * n_x * n_u),
        }
    }
    pub fn steps(&self) -> usize {
        self.t_s.len()
    }

    /// Appends the plant side of a step (its command and `ĝ` come from the
    /// controller side, which may be another process).
    pub fn push_truth(&mut self, step: &TruthView<'_>) {
        self.t_s.push(step.t_s);
        self.x.extend_from_slice(step.x);
        self.x_d.extend_from_slice(step.x_d);
        self.u_applied.extend_from_slice(step.u_applied);
        self.sensor_dropped.push(step.sensor_dropped);
        self.actuator_dropped.push(step.actuator_dropped);
        self.g.extend_from_slice(step.g);
    }

    /// FNV-1a over the bits of every state and command: two runs with the
    /// same digest went through the same numbers.
    pub fn digest(&self) -> String {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for v in self.x.iter().chain(&self.u).chain(&self.u_applied) {
            for b in v.to_bits().to_le_bytes() {
                h ^= b as u64;
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        }
        format!("{h:016x}")
    }
}

/// Which terms a run of `plant` is judged in: a synchronous machine (the
/// `vsm` preset's plant, state `[δ, ω]`) in its own ([`VsmCase`]), every
/// other plant in tracking. It reads what the plant is, never its `f` or `g`.
pub fn metrics_kind(plant: &PlantModel) -> MetricsKind {
    match plant {
        PlantModel::Vsm(p) => MetricsKind::Synchronous {
            nominal_hz: p.omega_nom_hz,
        },
        _ => MetricsKind::Tracking,
    }
}

/// The metrics of one run. A synchronous machine's run carries `vsm` and
/// its JSON has no tracking figures (no NRMSE or PCC of a constant
/// reference); read back, they are NaN.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(from = "RunMetricsJson", into = "RunMetricsJson")]
pub struct RunMetrics {
    pub tracking: TrackingMetrics,
    /// Mean cosine between `ĝ` and `g` (`null` in open loop).
    pub alignment: Option<f64>,
    /// A synchronous machine's frequency and angle ([`MetricsKind::Synchronous`]).
    pub vsm: Option<VsmCase>,
}

/// [`RunMetrics`] as JSON: the tracking figures flattened in, unless the
/// run is judged as a synchronous machine.
#[derive(Serialize, Deserialize, schemars::JsonSchema)]
#[schemars(rename = "RunMetrics")]
struct RunMetricsJson {
    /// The paper's tracking figures; absent for a synchronous machine.
    #[serde(flatten)]
    tracking: Option<TrackingMetrics>,
    /// Mean cosine between `ĝ` and `g` (`null` in open loop).
    alignment: Option<f64>,
    /// A synchronous machine's frequency error, RoCoF, time in band, angle
    /// error and loss of synchronism; absent for a tracking run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    vsm: Option<VsmCase>,
}

impl From<RunMetrics> for RunMetricsJson {
    fn from(m: RunMetrics) -> Self {
        Self {
            tracking: m.vsm.is_none().then_some(m.tracking),
            alignment: m.alignment,
            vsm: m.vsm,
        }
    }
}

impl From<RunMetricsJson> for RunMetrics {
    fn from(m: RunMetricsJson) -> Self {
        let undefined = crate::metrics::Accuracy {
            nrmse: f64::NAN,
            pcc: f64::NAN,
        };
        Self {
            tracking: m.tracking.unwrap_or(TrackingMetrics {
                ote: undefined,
                pcte: undefined,
                settle_s: None,
                settled: false,
            }),
            alignment: m.alignment,
            vsm: m.vsm,
        }
    }
}

impl RunMetrics {
    /// The tracking metrics of a run (and its identifier's alignment).
    pub fn of(tr: &Trajectory) -> Self {
        let m = tr.n_x * tr.n_u;
        Self {
            tracking: TrackingMetrics::of(&tr.t_s, &tr.x, &tr.x_d, tr.n_x),
            alignment: (!tr.g_hat.is_empty()).then(|| alignment(&tr.g_hat, &tr.g, m)),
            vsm: None,
        }
    }

    /// These metrics with the terms of `kind` added from the run's
    /// trajectory (`finished`: it ran to its end).
    pub fn judged_as(self, kind: MetricsKind, tr: &Trajectory, finished: bool) -> Self {
        let vsm = match kind {
            MetricsKind::Tracking => None,
            MetricsKind::Synchronous { nominal_hz } => Some(VsmCase::of_signals(
                &tr.t_s, &tr.x, &tr.x_d, tr.n_x, finished, nominal_hz,
            )),
        };
        Self { vsm, ..self }
    }
}
