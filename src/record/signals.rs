//! The recording's signals and where each one sits: the [`Layout`] of the
//! step table's columns (the plant's, the controller's, the present-state
//! estimate, `cos(ĝ, g)`, the link events) and [`Signals`], which puts each
//! side's values of a step in its row and writes the rows out a chunk at a
//! time.

use crate::aic::Telemetry;

use super::step_table::{StepTable, TABLE_ROWS};
use super::writer::RrdWriter;
use super::{EntityNames, RecordError, SeriesId, TruthSample, CHUNK_STEPS};

/// Checks that a sample's vector has the length the recording was made for.
fn check_len(
    step: u64,
    what: &'static str,
    values: &[f64],
    expected: usize,
) -> Result<(), RecordError> {
    if values.len() == expected {
        Ok(())
    } else {
        Err(RecordError::SampleShape {
            step,
            what,
            expected,
            found: values.len(),
        })
    }
}

/// Where each signal sits among the columns of the recording's
/// [`StepTable`]: per state its value, reference and error from the plant
/// and the input it applied; per state the controller's view and the
/// identifier's error, the command, the learning signals and the critic
/// weights from the controller; the delay-compensated present state;
/// `cos(ĝ, g)`; the link events.
#[derive(Debug, Clone, Copy)]
pub(super) struct Layout {
    pub(super) n_x: usize,
    pub(super) n_u: usize,
    pub(super) n_w: usize,
}

/// The link events, in their columns' order after the dense signals.
#[derive(Debug, Clone, Copy)]
pub(super) enum Event {
    SensorDropped,
    ActuatorDropped,
    CommandMissing,
    StateEstimated,
    SensorDelay,
    ActuatorDelay,
    SensorBurst,
    ActuatorBurst,
}

impl Event {
    /// The levels that keep the kinds of dropout on separate rows of their
    /// plot; an estimate follows a lost sample, below them.
    const SENSOR_DROPPED: f64 = 1.0;
    const ACTUATOR_DROPPED: f64 = 2.0;
    const COMMAND_MISSING: f64 = 3.0;
    const STATE_ESTIMATED: f64 = 0.5;
}

impl Layout {
    pub(super) fn new(names: &EntityNames) -> Self {
        Self {
            n_x: names.states.len(),
            n_u: names.inputs.len(),
            n_w: names.critic_weights.len(),
        }
    }
    /// The plant's `x, x_d, e` of state 0, then of state 1, …, then `u` applied.
    pub(super) fn plant(&self) -> usize {
        0
    }
    /// The controller's `x_s, x̃` of state 0, …, then `u`, `δ`, `V̂`, `J_a`,
    /// the mean actor gradient and the weights.
    pub(super) fn controller(&self) -> usize {
        3 * self.n_x + self.n_u
    }
    pub(super) fn present(&self) -> usize {
        self.controller() + 2 * self.n_x + self.n_u + 4 + self.n_w
    }
    pub(super) fn alignment(&self) -> usize {
        self.present() + self.n_x
    }
    /// The signals every step has (some of them).
    pub(super) fn dense(&self) -> usize {
        self.alignment() + 1
    }
    pub(super) fn event(&self, event: Event) -> usize {
        self.dense() + event as usize
    }

    /// Every signal, in column order.
    pub(super) fn ids(&self, names: &EntityNames) -> Vec<SeriesId> {
        let plant = (0..self.n_x)
            .flat_map(|i| {
                [
                    names.tracking_actual(i),
                    names.tracking_reference(i),
                    names.error(i),
                ]
            })
            .chain((0..self.n_u).map(|j| names.control_applied(j)));
        let controller = (0..self.n_x)
            .flat_map(|i| [names.tracking_controller_view(i), names.identifier_error(i)])
            .chain((0..self.n_u).map(|j| names.control_computed(j)))
            .chain([
                names.critic_td_error(),
                names.critic_value(),
                names.actor_objective(),
                names.actor_gradient_mean(),
            ])
            .chain((0..self.n_w).map(|k| names.critic_weight(k)));
        let present = (0..self.n_x).map(|i| names.tracking_present_estimate(i));
        let events = [
            names.links_sensor_dropped(),
            names.links_actuator_dropped(),
            names.links_command_missing(),
            names.links_state_estimated(),
            names.links_sensor_delay(),
            names.links_actuator_delay(),
            names.links_sensor_burst(),
            names.links_actuator_burst(),
        ];
        plant
            .chain(controller)
            .chain(present)
            .chain([names.identifier_alignment()])
            .chain(events)
            .collect()
    }
}

/// The recording's signals: a table of the steps not written yet, and one
/// of values that came after their step's row had been written (a loss
/// burst's length, known when it ends; a side far behind the other),
/// written once it holds a chunk's worth or at the end.
#[derive(Debug)]
pub(super) struct Signals {
    pub(super) layout: Layout,
    pub(super) table: StepTable,
    pub(super) late: StepTable,
    /// The last step written from `table`.
    pub(super) written_through: Option<i64>,
    /// Per link, the burst of losses going on: its first step and time,
    /// and its length so far.
    pub(super) open_bursts: [Option<(u64, f64, u64)>; 2],
}

impl Signals {
    pub(super) fn new(names: &EntityNames) -> Result<Self, RecordError> {
        let layout = Layout::new(names);
        Ok(Self {
            layout,
            table: StepTable::new(names.signals(), layout.ids(names))?,
            late: StepTable::new(names.signals(), layout.ids(names))?,
            written_through: None,
            open_bursts: [None, None],
        })
    }

    /// The table that holds `step`'s row, and the row.
    pub(super) fn row(&mut self, step: u64, t_s: f64) -> (&mut StepTable, usize) {
        let table = if self.written_through.is_some_and(|w| step as i64 <= w) {
            &mut self.late
        } else {
            &mut self.table
        };
        let row = table.row(step, t_s);
        (table, row)
    }

    /// Fails, recording nothing, when the sample's vectors do not fit.
    pub(super) fn truth(&mut self, s: &TruthSample<'_>) -> Result<(), RecordError> {
        let Layout { n_x, n_u, .. } = self.layout;
        check_len(s.step, "x", s.x, n_x)?;
        check_len(s.step, "x_d", s.x_d, n_x)?;
        check_len(s.step, "u_applied", s.u_applied, n_u)?;
        let layout = self.layout;
        let (table, row) = self.row(s.step, s.t_s);
        let mut column = layout.plant();
        for (x, x_d) in s.x.iter().zip(s.x_d) {
            for v in [*x, *x_d, x - x_d] {
                table.set(row, column, v);
                column += 1;
            }
        }
        for u in s.u_applied {
            table.set(row, column, *u);
            column += 1;
        }
        for (happened, event, level) in [
            (
                s.sensor_dropped,
                Event::SensorDropped,
                Event::SENSOR_DROPPED,
            ),
            (
                s.actuator_dropped,
                Event::ActuatorDropped,
                Event::ACTUATOR_DROPPED,
            ),
            (
                s.command_missing,
                Event::CommandMissing,
                Event::COMMAND_MISSING,
            ),
        ] {
            if happened {
                table.set(row, layout.event(event), level);
            }
        }
        for (delay, event) in [
            (s.sensor_delay_steps, Event::SensorDelay),
            (s.actuator_delay_steps, Event::ActuatorDelay),
        ] {
            if delay > 0 {
                table.set(row, layout.event(event), delay as f64);
            }
        }
        for (link, lost) in [s.sensor_lost, s.actuator_lost].into_iter().enumerate() {
            match (lost, &mut self.open_bursts[link]) {
                (true, Some((_, _, length))) => *length += 1,
                (true, None) => self.open_bursts[link] = Some((s.step, s.t_s, 1)),
                (false, _) => self.close_burst(link),
            }
        }
        Ok(())
    }

    /// Logs the burst of link `link` (0 sensor, 1 actuator) going on, if
    /// any, at its first step.
    pub(super) fn close_burst(&mut self, link: usize) {
        if let Some((step, t_s, length)) = self.open_bursts[link].take() {
            let event = [Event::SensorBurst, Event::ActuatorBurst][link];
            let column = self.layout.event(event);
            let (table, row) = self.row(step, t_s);
            table.set(row, column, length as f64);
        }
    }

    /// Fails, recording nothing, when the telemetry's vectors do not fit.
    pub(super) fn controller(
        &mut self,
        step: u64,
        t_s: f64,
        s: &Telemetry<'_>,
    ) -> Result<(), RecordError> {
        let Layout { n_x, n_u, n_w } = self.layout;
        check_len(step, "x_s", s.x_s, n_x)?;
        check_len(step, "u", s.u, n_u)?;
        // A baseline has no identifier and no critic: those cells stay empty.
        if !s.identifier_error.is_empty() {
            check_len(step, "identifier_error", s.identifier_error, n_x)?;
        }
        if !s.critic_weights.is_empty() {
            check_len(step, "critic_weights", s.critic_weights, n_w)?;
        }
        if !s.x_present.is_empty() {
            check_len(step, "x_present", s.x_present, n_x)?;
        }
        let layout = self.layout;
        let (table, row) = self.row(step, t_s);
        let mut column = layout.controller();
        let aic = !s.critic_weights.is_empty();
        // `None` leaves the cell empty.
        let mut put = |v: Option<f64>| {
            if let Some(v) = v {
                table.set(row, column, v);
            }
            column += 1;
        };
        for (j, x_s) in s.x_s.iter().enumerate() {
            put(Some(*x_s));
            put(s.identifier_error.get(j).copied());
        }
        s.u.iter().for_each(|u| put(Some(*u)));
        put(aic.then_some(s.td_error));
        put(aic.then_some(s.value));
        put(Some(s.actor_objective));
        put(aic.then_some(s.actor_gradient_mean));
        s.critic_weights.iter().for_each(|w| put(Some(*w)));
        for (i, x) in s.x_present.iter().enumerate() {
            table.set(row, layout.present() + i, *x);
        }
        if s.estimated {
            table.set(
                row,
                layout.event(Event::StateEstimated),
                Event::STATE_ESTIMATED,
            );
        }
        Ok(())
    }

    /// `cos(ĝ, g)` of `step`.
    pub(super) fn alignment(&mut self, step: u64, t_s: f64, cosine: f64) {
        let column = self.layout.alignment();
        let (table, row) = self.row(step, t_s);
        table.set(row, column, cosine);
    }

    /// Writes the oldest chunk's worth of rows once the table holds more
    /// than that and its slack, and the late values once they fill a chunk;
    /// everything when `all`.
    pub(super) fn flush(&mut self, rec: &mut RrdWriter, all: bool) -> Result<(), RecordError> {
        while self.table.len() >= TABLE_ROWS || (all && self.table.len() > 0) {
            let n = CHUNK_STEPS.min(self.table.len());
            self.written_through = Some(self.table.steps[n - 1]);
            self.table.flush(rec, n)?;
        }
        if all || self.late.len() >= CHUNK_STEPS {
            while self.late.len() > 0 {
                self.late.flush(rec, CHUNK_STEPS)?;
            }
        }
        Ok(())
    }
}
