//! The dashboards: what the Rerun viewer shows of a run (one per scenario) or
//! of a sweep, described once as plain data ([`Dashboard`]) and turned into a
//! Rerun blueprint. The same description decides the entity paths the
//! recorder writes ([`EntityNames`]), so a panel cannot point at a signal that
//! is not recorded.
//!
//! `aic dashboards --out dashboards/` writes each blueprint as `.rbl` (what the
//! viewer opens) and its description as `.json` (what a reviewer diffs). A
//! blueprint file holds random view ids and row ids, so the drift test compares
//! the `.json` text and the views found inside the `.rbl`, not its bytes.
//!
//! The run dashboard's tabs are built one builder per part of the run, in
//! `dashboard/run.rs`; the sweep's, smaller, here.

mod run;

use serde::Serialize;

/// One panel of a dashboard.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Panel {
    /// Line plots of every scalar entity under `origin` (or of `contents`),
    /// or, when `series` is given, of exactly those signals.
    TimeSeries {
        name: String,
        origin: String,
        #[serde(skip_serializing_if = "Vec::is_empty")]
        contents: Vec<String>,
        #[serde(skip_serializing_if = "Vec::is_empty")]
        series: Vec<Series>,
    },
    Spatial2d {
        name: String,
        origin: String,
    },
    Spatial3d {
        name: String,
        origin: String,
    },
    Text {
        name: String,
        origin: String,
    },
    TextLog {
        name: String,
        origin: String,
    },
}

impl Panel {
    pub fn name(&self) -> &str {
        match self {
            Panel::TimeSeries { name, .. }
            | Panel::Spatial2d { name, .. }
            | Panel::Spatial3d { name, .. }
            | Panel::Text { name, .. }
            | Panel::TextLog { name, .. } => name,
        }
    }
    pub fn origin(&self) -> &str {
        match self {
            Panel::TimeSeries { origin, .. }
            | Panel::Spatial2d { origin, .. }
            | Panel::Spatial3d { origin, .. }
            | Panel::Text { origin, .. }
            | Panel::TextLog { origin, .. } => origin,
        }
    }
    /// The Rerun view class this panel becomes.
    pub fn view_class(&self) -> &'static str {
        match self {
            Panel::TimeSeries { .. } => "TimeSeries",
            Panel::Spatial2d { .. } => "2D",
            Panel::Spatial3d { .. } => "3D",
            Panel::Text { .. } => "TextDocument",
            Panel::TextLog { .. } => "TextLog",
        }
    }
}

fn series(name: &str, origin: &str) -> Panel {
    Panel::TimeSeries {
        name: name.into(),
        origin: origin.into(),
        contents: Vec::new(),
        series: Vec::new(),
    }
}

/// A panel of the given signals, drawn as lines with their own names and
/// colours; its origin is the first one's entity.
fn lines(name: &str, series: Vec<Series>) -> Panel {
    Panel::TimeSeries {
        name: name.into(),
        origin: series
            .first()
            .map_or_else(String::new, |s| s.id.entity.clone()),
        contents: Vec::new(),
        series,
    }
}

/// The component of [`SIGNALS`] every signal of a step is a field of: one
/// struct per row.
pub const STEP_COMPONENT: &str = "step:signals";

/// One signal of a run, named as a component `group:field` of an entity.
/// Every signal of a step (the plant's, the controller's, the alignment and
/// the link events) is a field of [`STEP_COMPONENT`] of one entity,
/// [`SIGNALS`]: one chunk per flush with one data column, one set of row ids
/// and time columns for all of them, a signal absent at a step (an event, a
/// side that did not report) null in its field. A panel plots a signal
/// through a visualizer mapped onto that component with the signal's
/// [`SeriesId::selector`].
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
pub struct SeriesId {
    /// The entity path, without a leading `/`.
    pub entity: String,
    /// The component, `archetype:field`.
    pub component: String,
}

impl SeriesId {
    /// Signal `field` of `group` (`plant`, `controller`, …): component
    /// `group:field` of [`SIGNALS`].
    fn new(group: &str, field: &str) -> Self {
        Self {
            entity: SIGNALS.to_string(),
            component: format!("{group}:{field}"),
        }
    }
    /// The archetype part of the component.
    pub fn archetype(&self) -> &str {
        self.component.split(':').next().unwrap_or_default()
    }
    /// The signal's field in [`STEP_COMPONENT`]: the component with `__`
    /// for `:` (a selector takes bare names).
    pub fn field(&self) -> String {
        self.component.replace(':', "__")
    }
    /// The selector that picks the signal out of [`STEP_COMPONENT`]; `!`
    /// makes a step without its value a null row (no point), not a null
    /// point.
    pub fn selector(&self) -> String {
        format!(".{}!", self.field())
    }
    /// How `tests/support/read_rrd.py` names the signal: `/entity#component`.
    pub fn key(&self) -> String {
        format!("/{}#{}", self.entity, self.component)
    }
}

/// How a panel draws a signal: as a line, or as a point at each step it has
/// a value (an event).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SeriesStyle {
    Line,
    Points,
}

/// A signal as a panel draws it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Series {
    #[serde(flatten)]
    pub id: SeriesId,
    /// Its name in the legend.
    pub name: String,
    pub color: [u8; 3],
    pub style: SeriesStyle,
    /// The line's width, or the points' size.
    pub width: f32,
}

impl Series {
    fn new(id: SeriesId, name: impl Into<String>, color: [u8; 3], width: f32) -> Self {
        Self {
            id,
            name: name.into(),
            color,
            style: SeriesStyle::Line,
            width,
        }
    }
    /// A signal drawn as points of `size`.
    fn points(id: SeriesId, name: impl Into<String>, color: [u8; 3], size: f32) -> Self {
        Self {
            style: SeriesStyle::Points,
            ..Self::new(id, name, color, size)
        }
    }
}

/// A tab of panels laid out in a grid.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Tab {
    pub name: String,
    pub panels: Vec<Panel>,
}

/// A whole dashboard: the application it belongs to and its tabs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Dashboard {
    /// File stem in `dashboards/`.
    pub name: String,
    /// The Rerun application id of the recordings it lays out.
    pub application_id: String,
    pub tabs: Vec<Tab>,
}

/// The recording's application id of a scenario: one per scenario, so that
/// each keeps its own default layout in the viewer.
pub fn application_id(scenario: &str) -> String {
    format!("aic-cosim-{scenario}")
}

// The roots of the entity tree that more than one path hangs from.
const ERROR_PLANE: &str = "error_plane";
const METRICS: &str = "metrics";
const EVENTS: &str = "events";
/// The entity of every signal of a step, each a component `group:field`.
pub const SIGNALS: &str = "signals";
// The groups of signals, the first part of their components.
/// The plant side's signals of every step (truth frames).
const PLANT: &str = "plant";
/// The controller side's signals of every step (telemetry).
const CONTROLLER: &str = "controller";
/// The controller's estimate of the present state, at the steps it makes one.
const PRESENT: &str = "present";
/// `cos(ĝ, g)`, at the steps both sides are known.
const ALIGNMENT: &str = "alignment";
/// The link events, at the steps they happen.
const LINKS: &str = "links";
const GREY: [u8; 3] = [90, 90, 90];

/// Names of a scenario's states and inputs, used in legends,
/// and every entity path of a run's recording: the recorder writes these
/// paths and the dashboard shows them, so both come from here.
#[derive(Debug, Clone, PartialEq)]
pub struct EntityNames {
    pub scenario: String,
    pub states: Vec<String>,
    pub inputs: Vec<String>,
    /// Critic weight labels `w[i,j]`, one per quadratic monomial `e_i e_j`.
    pub critic_weights: Vec<String>,
    /// The run's controller (AIC unless told otherwise, [`Self::with_kind`]).
    pub kind: crate::control::KindName,
}

impl EntityNames {
    /// The names for a scenario: the VSM's states are `delta` and `omega`; any
    /// other plant's are `x1…`, its inputs `u1…`.
    pub fn new(scenario: &str, n_x: usize, n_u: usize) -> Self {
        let states = if scenario == "vsm" && n_x == 2 {
            vec!["delta".to_string(), "omega".to_string()]
        } else {
            (1..=n_x).map(|i| format!("x{i}")).collect()
        };
        let mut critic_weights = Vec::new();
        for i in 1..=n_x {
            for j in i..=n_x {
                critic_weights.push(format!("w{i}{j}"));
            }
        }
        Self {
            scenario: scenario.to_string(),
            states,
            inputs: (1..=n_u).map(|j| format!("u{j}")).collect(),
            critic_weights,
            kind: Default::default(),
        }
    }

    /// The names of a run of `kind`.
    pub fn with_kind(mut self, kind: crate::control::KindName) -> Self {
        self.kind = kind;
        self
    }

    /// Whether the run's law learns (AIC's kinds): what its learning tab
    /// and value surface show exists.
    pub fn learns(&self) -> bool {
        self.kind.is_aic()
    }

    /// The recording's application id: the scenario's for AIC, with the
    /// kind for any other controller, so that the viewer keeps one layout
    /// per controller and never shows a PID run AIC's empty panels.
    pub fn application_id(&self) -> String {
        match self.kind == crate::control::KindName::default() {
            true => application_id(&self.scenario),
            false => format!("{}-{}", application_id(&self.scenario), self.kind),
        }
    }

    /// The entity of every signal of a step.
    pub fn signals(&self) -> String {
        SIGNALS.into()
    }
    /// State `i` as the plant has it.
    pub fn tracking_actual(&self, i: usize) -> SeriesId {
        SeriesId::new(PLANT, &self.states[i])
    }
    /// The reference of state `i`.
    pub fn tracking_reference(&self, i: usize) -> SeriesId {
        SeriesId::new(PLANT, &format!("{}_d", self.states[i]))
    }
    /// State `i` as the controller used it (measured or estimated).
    pub fn tracking_controller_view(&self, i: usize) -> SeriesId {
        SeriesId::new(CONTROLLER, &format!("{}_s", self.states[i]))
    }
    /// The tracking error of state `i`.
    pub fn error(&self, i: usize) -> SeriesId {
        SeriesId::new(PLANT, &format!("e_{}", self.states[i]))
    }
    /// Input `j` as the controller computed it.
    pub fn control_computed(&self, j: usize) -> SeriesId {
        SeriesId::new(CONTROLLER, &self.inputs[j])
    }
    /// Input `j` as the plant applied it.
    pub fn control_applied(&self, j: usize) -> SeriesId {
        SeriesId::new(PLANT, &format!("{}_applied", self.inputs[j]))
    }
    /// No sensor sample reached the controller (at level 1).
    pub fn links_sensor_dropped(&self) -> SeriesId {
        SeriesId::new(LINKS, "sensor_dropped")
    }
    /// No command was applied (at level 2).
    pub fn links_actuator_dropped(&self) -> SeriesId {
        SeriesId::new(LINKS, "actuator_dropped")
    }
    /// The command never arrived (at level 3).
    pub fn links_command_missing(&self) -> SeriesId {
        SeriesId::new(LINKS, "command_missing")
    }
    /// The delay of each late sample, at its arrival.
    pub fn links_sensor_delay(&self) -> SeriesId {
        SeriesId::new(LINKS, "sensor_delay_steps")
    }
    pub fn links_actuator_delay(&self) -> SeriesId {
        SeriesId::new(LINKS, "actuator_delay_steps")
    }
    /// The length of each burst of lost samples, at its first step.
    pub fn links_sensor_burst(&self) -> SeriesId {
        SeriesId::new(LINKS, "sensor_burst_steps")
    }
    pub fn links_actuator_burst(&self) -> SeriesId {
        SeriesId::new(LINKS, "actuator_burst_steps")
    }
    /// The controller's estimate of state `i` at the present step, when it
    /// compensates a delay.
    pub fn tracking_present_estimate(&self, i: usize) -> SeriesId {
        SeriesId::new(PRESENT, &self.states[i])
    }
    /// The controller estimated the state (at level 0.5).
    pub fn links_state_estimated(&self) -> SeriesId {
        SeriesId::new(LINKS, "state_estimated")
    }
    pub fn critic_td_error(&self) -> SeriesId {
        SeriesId::new(CONTROLLER, "td_error")
    }
    pub fn critic_value(&self) -> SeriesId {
        SeriesId::new(CONTROLLER, "value")
    }
    pub fn critic_weight(&self, k: usize) -> SeriesId {
        SeriesId::new(CONTROLLER, &self.critic_weights[k])
    }
    pub fn actor_objective(&self) -> SeriesId {
        SeriesId::new(CONTROLLER, "actor_objective")
    }
    pub fn actor_gradient_mean(&self) -> SeriesId {
        SeriesId::new(CONTROLLER, "actor_gradient_mean")
    }
    /// The identifier's error `x − x̂` of state `i`.
    pub fn identifier_error(&self, i: usize) -> SeriesId {
        SeriesId::new(CONTROLLER, &format!("x_tilde_{}", self.states[i]))
    }
    /// `cos(ĝ, g)` per step.
    pub fn identifier_alignment(&self) -> SeriesId {
        SeriesId::new(ALIGNMENT, "cos")
    }
    /// The `(e₁, e₂)` plane: the path, the current point and the origin.
    pub fn error_plane(&self) -> String {
        ERROR_PLANE.into()
    }
    /// The marker at `e = 0`.
    pub fn error_plane_reference(&self) -> String {
        format!("{ERROR_PLANE}/reference")
    }
    /// The error at the last flushed step.
    pub fn error_plane_now(&self) -> String {
        format!("{ERROR_PLANE}/now")
    }
    /// The path's strip number `segment` (one per chunk).
    pub fn error_plane_path(&self, segment: u64) -> String {
        format!("{ERROR_PLANE}/path/{segment:05}")
    }
    pub fn value_surface(&self) -> String {
        "value_surface".into()
    }
    /// The run's spec, then its end and metrics, as text.
    pub fn summary(&self) -> String {
        "summary".into()
    }
    /// The group of the final metrics.
    pub fn metric_group(&self) -> String {
        METRICS.into()
    }
    /// A final metric, `name` one of [`super::METRIC_NAMES`] or `alignment`.
    pub fn metric(&self, name: &str) -> String {
        format!("{METRICS}/{name}")
    }
    /// The text log of status events.
    pub fn events(&self) -> String {
        EVENTS.into()
    }
}

/// The application id of sweep recordings.
pub const SWEEP_APPLICATION_ID: &str = "aic-cosim-sweep";

/// Every entity path of a sweep's recording, for the recorder and the
/// dashboard alike.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SweepEntityNames;

impl SweepEntityNames {
    /// A final metric of the runs of one system, against the run's index.
    pub fn metric(&self, system: &str, metric: &str) -> String {
        format!("sweep/{system}/{metric}")
    }
    /// A final metric of the runs of one system with one controller, in a
    /// sweep of controllers: under [`Self::metric`], so that the system's
    /// panel (all of its origin's subtree) draws a line per controller,
    /// named by it.
    pub fn controller_metric(&self, system: &str, controller: &str, metric: &str) -> String {
        format!("{}/{controller}", self.metric(system, metric))
    }
    /// The sweep's spec while it runs, then the aggregated table.
    pub fn table(&self) -> String {
        "table".into()
    }
    /// One line per ended run.
    pub fn events(&self) -> String {
        EVENTS.into()
    }
}

/// The sweep dashboard: per system, each metric against the cell index (a
/// line per controller in a sweep of controllers, each under the panel's
/// origin), and the aggregated table as text.
pub fn sweep_dashboard() -> Dashboard {
    let names = SweepEntityNames;
    let mut tabs = Vec::new();
    for system in crate::scenario::SCENARIO_NAMES {
        tabs.push(Tab {
            name: system.to_uppercase(),
            panels: super::METRIC_NAMES
                .iter()
                .map(|m| series(&format!("{system}: {m} per run"), &names.metric(system, m)))
                .collect(),
        });
    }
    tabs.push(Tab {
        name: "Table".into(),
        panels: vec![
            Panel::Text {
                name: "Aggregated table".into(),
                origin: names.table(),
            },
            Panel::TextLog {
                name: "Runs".into(),
                origin: names.events(),
            },
        ],
    });
    Dashboard {
        name: "sweep".into(),
        application_id: SWEEP_APPLICATION_ID.into(),
        tabs,
    }
}

/// Every dashboard `dashboards/` holds: one per scenario and the sweep's.
pub fn all_dashboards() -> Vec<Dashboard> {
    let mut all: Vec<Dashboard> = crate::scenario::all_scenarios()
        .iter()
        .map(|sc| EntityNames::new(&sc.name, sc.x0.len(), sc.controller.n_u).dashboard())
        .collect();
    all.push(sweep_dashboard());
    all
}

impl Dashboard {
    /// The description as pretty JSON, newline-terminated (the `.json` file).
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("dashboards serialise") + "\n"
    }

    /// The Rerun blueprint.
    pub fn blueprint(&self) -> rerun::blueprint::Blueprint {
        use rerun::blueprint::components::PanelState;
        use rerun::blueprint::{
            BlueprintPanel, ContainerLike, Grid, Spatial2DView, Spatial3DView, Tabs,
            TextDocumentView, TextLogView, TimePanel, TimeSeriesView,
        };
        let tabs: Vec<ContainerLike> = self
            .tabs
            .iter()
            .map(|tab| {
                let views: Vec<ContainerLike> = tab
                    .panels
                    .iter()
                    .map(|p| -> ContainerLike {
                        match p {
                            Panel::TimeSeries {
                                name,
                                origin,
                                contents,
                                series,
                            } => {
                                let mut v =
                                    TimeSeriesView::new(name.as_str()).with_origin(origin.as_str());
                                if !contents.is_empty() {
                                    v = v.with_contents(contents.iter().cloned());
                                }
                                if !series.is_empty() {
                                    v = with_series(v, series);
                                }
                                v.into()
                            }
                            Panel::Spatial2d { name, origin } => Spatial2DView::new(name.as_str())
                                .with_origin(origin.as_str())
                                .into(),
                            Panel::Spatial3d { name, origin } => Spatial3DView::new(name.as_str())
                                .with_origin(origin.as_str())
                                .into(),
                            Panel::Text { name, origin } => TextDocumentView::new(name.as_str())
                                .with_origin(origin.as_str())
                                .into(),
                            Panel::TextLog { name, origin } => TextLogView::new(name.as_str())
                                .with_origin(origin.as_str())
                                .into(),
                        }
                    })
                    .collect();
                Grid::new(views).with_name(tab.name.as_str()).into()
            })
            .collect();
        rerun::blueprint::Blueprint::new(Tabs::new(tabs))
            .with_auto_views(false)
            .with_blueprint_panel(BlueprintPanel::new().with_state(PanelState::Collapsed))
            .with_time_panel(
                TimePanel::new()
                    .with_state(PanelState::Expanded)
                    .with_timeline("sim_time"),
            )
    }

    /// The blueprint as the bytes of an `.rbl` file.
    pub fn rbl_bytes(&self) -> Result<Vec<u8>, super::RecordError> {
        super::blueprint_file_bytes(&self.application_id, &self.blueprint())
    }
}

/// A time series view of exactly `series`: its contents are their entities,
/// and each entity gets one line visualizer per signal, reading the
/// signal's component as its scalars and styled with its name and colour.
fn with_series(
    view: rerun::blueprint::TimeSeriesView,
    series: &[Series],
) -> rerun::blueprint::TimeSeriesView {
    use rerun::blueprint::VisualizerComponentMapping;
    use rerun::external::re_sdk_types::VisualizableArchetype as _;
    let mut entities: Vec<&str> = series.iter().map(|s| s.id.entity.as_str()).collect();
    entities.dedup();
    let mut view = view.with_contents(entities.iter().map(|e| format!("/{e}")));
    for entity in entities {
        let visualizers = series.iter().filter(|s| s.id.entity == entity).map(|s| {
            let visualizer = match s.style {
                SeriesStyle::Line => rerun::SeriesLines::new()
                    .with_names([s.name.as_str()])
                    .with_colors([s.color])
                    .with_widths([s.width])
                    .visualizer(),
                SeriesStyle::Points => rerun::SeriesPoints::new()
                    .with_names([s.name.as_str()])
                    .with_colors([s.color])
                    .with_marker_sizes([s.width])
                    .visualizer(),
            };
            visualizer.with_mappings([
                VisualizerComponentMapping::new_source_component_with_selector(
                    "Scalars:scalars",
                    STEP_COMPONENT,
                    s.id.selector(),
                )
                .into(),
            ])
        });
        view = view.with_overrides(entity, visualizers.collect::<Vec<_>>());
    }
    view
}

/// Writes `{name}.rbl` and `{name}.json` of every dashboard into `dir`.
pub fn export_dashboards(
    dir: &std::path::Path,
) -> Result<Vec<std::path::PathBuf>, super::RecordError> {
    std::fs::create_dir_all(dir).map_err(|e| super::RecordError::io(dir, e))?;
    let mut written = Vec::new();
    for d in all_dashboards() {
        for (ext, bytes) in [("rbl", d.rbl_bytes()?), ("json", d.to_json().into_bytes())] {
            let path = dir.join(format!("{}.{ext}", d.name));
            super::write_atomically(&path, &bytes)?;
            written.push(path);
        }
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_scenario_has_a_dashboard_over_its_own_states() {
        let all = all_dashboards();
        let names: Vec<&str> = all.iter().map(|d| d.name.as_str()).collect();
        assert_eq!(names, ["simo", "mimo", "vsm", "sweep"]);
        let vsm = &all[2];
        let names: Vec<&str> = vsm.tabs[0].panels.iter().map(|p| p.name()).collect();
        assert_eq!(
            names,
            [
                "delta and its reference",
                "omega and its reference",
                "Tracking errors x − x_d"
            ]
        );
        let Panel::TimeSeries { series, .. } = &vsm.tabs[0].panels[1] else {
            panic!("a time series");
        };
        assert_eq!(series[2].id.key(), "/signals#plant:omega");
        assert_eq!(vsm.application_id, "aic-cosim-vsm");
    }

    #[test]
    fn checked_in_dashboards_match_the_code() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("dashboards");
        for d in all_dashboards() {
            let path = dir.join(format!("{}.json", d.name));
            let on_disk = std::fs::read_to_string(&path).unwrap_or_else(|e| {
                panic!(
                    "{}: {e}; run `aic dashboards --out dashboards`",
                    path.display()
                )
            });
            assert_eq!(
                on_disk,
                d.to_json(),
                "{} drifted from the code; run `aic dashboards --out dashboards`",
                path.display()
            );
            let rbl = dir.join(format!("{}.rbl", d.name));
            let meta = std::fs::metadata(&rbl).unwrap_or_else(|e| {
                panic!(
                    "{}: {e}; run `aic dashboards --out dashboards`",
                    rbl.display()
                )
            });
            assert!(meta.len() > 0, "{} is empty", rbl.display());
        }
    }
}
