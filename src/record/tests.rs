//! The recorder against the files it writes: every dashboard panel shows
//! something the recorder writes, values find their step's row, a recording
//! appears only when finished, the blueprint goes first.

use super::recorder::heat;
use super::signals::{Event, Signals};
use super::step_table::StepTable;
use super::*;
use crate::aic::Telemetry;
use rerun::external::re_log_types::LogMsg;
use rerun::TextLog;
use std::collections::BTreeSet;
use std::path::Path;

/// The entities a recording file holds data for at some step (a style or
/// a note logged once as static data shows nothing in a time panel), and
/// the signals valued at some step among them as [`SeriesId::key`]s.
fn timed_entities(path: &Path) -> BTreeSet<String> {
    use rerun::external::re_log_encoding::DecoderApp;
    use rerun::external::re_log_types::{LogMsg, StoreKind};
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut entities = BTreeSet::new();
    for msg in DecoderApp::decode_lazy(file) {
        if let LogMsg::ArrowMsg(store, arrow) = msg.unwrap() {
            let chunk = rerun::log::Chunk::from_arrow_msg(&arrow).unwrap();
            if store.kind() == StoreKind::Recording && !chunk.is_static() {
                let entity = chunk.entity_path().to_string();
                // A signal counts where it has a value: every chunk
                // holds every field of the step component, most of the
                // events null.
                use rerun::external::arrow::array::{Array as _, AsArray as _};
                for component in chunk.components_identifiers() {
                    let Some(list) = chunk.components().get_array(component) else {
                        continue;
                    };
                    if component.as_str() == dashboard::STEP_COMPONENT {
                        let rows = list.values().as_struct();
                        for (field, values) in rows.fields().iter().zip(rows.columns()) {
                            if values.null_count() < values.len() {
                                let name = field.name().replace("__", ":");
                                entities.insert(format!("{entity}#{name}"));
                            }
                        }
                    } else if list.null_count() < list.len() {
                        entities.insert(format!("{entity}#{component}"));
                    }
                }
                entities.insert(entity);
            }
        }
    }
    entities
}

/// The panels of `dashboard` with no written entity at or under their
/// origin (or one of their contents), or with a signal not written.
fn panels_showing_nothing(dashboard: &Dashboard, written: &BTreeSet<String>) -> Vec<String> {
    let shows = |path: &str| {
        let path = format!("/{path}");
        written
            .iter()
            .any(|e| *e == path || e.starts_with(&format!("{path}/")))
    };
    let mut empty = Vec::new();
    for panel in dashboard.tabs.iter().flat_map(|t| &t.panels) {
        let (contents, series) = match panel {
            dashboard::Panel::TimeSeries {
                contents, series, ..
            } => (contents.as_slice(), series.as_slice()),
            _ => (&[][..], &[][..]),
        };
        for path in std::iter::once(panel.origin()).chain(contents.iter().map(String::as_str)) {
            if !shows(path) {
                empty.push(format!("{}: {path}", panel.name()));
            }
        }
        for s in series {
            if !written.contains(&s.id.key()) {
                empty.push(format!("{}: {}", panel.name(), s.id.key()));
            }
        }
    }
    empty
}

#[test]
fn no_two_signals_share_a_component() {
    for sc in crate::scenario::all_scenarios() {
        let names = EntityNames::new(&sc.name, sc.x0.len(), sc.controller.n_u);
        let signals = Signals::new(&names).unwrap();
        let ids: Vec<&SeriesId> = signals.table.columns.iter().map(|c| &c.id).collect();
        let distinct: BTreeSet<&SeriesId> = ids.iter().copied().collect();
        assert_eq!(distinct.len(), ids.len(), "{}: {ids:?}", sc.name);
        // Three per state and one per input from the plant, three per
        // state (with the present estimate), one per input, four learning
        // signals and the weights from the controller, the alignment;
        // then four kinds of event and each link's delays and bursts.
        let (n_x, n_u) = (names.states.len(), names.inputs.len());
        let dense = 3 * n_x + n_u + 3 * n_x + n_u + 4 + names.critic_weights.len() + 1;
        assert_eq!(signals.layout.dense(), dense, "{}", sc.name);
        assert_eq!(ids.len(), dense + 8, "{}", sc.name);
        // One entity holds them all: one chunk per flush.
        let entities: BTreeSet<&str> = ids.iter().map(|s| s.entity.as_str()).collect();
        assert_eq!(
            entities,
            BTreeSet::from([dashboard::SIGNALS]),
            "{}",
            sc.name
        );
        // Each signal's column is where the layout says.
        let layout = signals.layout;
        let at = |column: usize| ids[column].clone();
        assert_eq!(at(layout.plant() + 2), names.error(0));
        assert_eq!(at(layout.controller()), names.tracking_controller_view(0));
        assert_eq!(at(layout.present()), names.tracking_present_estimate(0));
        assert_eq!(at(layout.alignment()), names.identifier_alignment());
        assert_eq!(
            at(layout.event(Event::StateEstimated)),
            names.links_state_estimated()
        );
        assert_eq!(
            at(layout.event(Event::ActuatorBurst)),
            names.links_actuator_burst()
        );
    }
}

/// A table's values of `column` by step, from its buffered rows.
fn buffered(table: &StepTable, column: usize) -> Vec<(i64, f64)> {
    (0..table.len())
        .filter_map(|row| table.get(row, column).map(|v| (table.steps[row], v)))
        .collect()
}

#[test]
fn values_find_their_step_s_row_in_any_order_and_late_ones_a_row_of_their_own() {
    let names = EntityNames::new("simo", 2, 1);
    let mut signals = Signals::new(&names).unwrap();
    let cos = signals.layout.alignment();
    // The controller's side ahead of the truth's, then an older step.
    signals.alignment(5, 0.05, 0.5);
    signals.alignment(3, 0.03, 0.25);
    signals.alignment(5, 0.05, 0.75);
    signals.alignment(4, 0.04, 1.0);
    assert_eq!(signals.table.steps, vec![3, 4, 5]);
    assert_eq!(
        buffered(&signals.table, cos),
        vec![(3, 0.25), (4, 1.0), (5, 0.75)]
    );
    assert!(buffered(&signals.table, 0).is_empty());
    // Once step 4's row is written, a value of step 4 goes to the late table.
    signals.written_through = Some(4);
    signals.alignment(4, 0.04, 2.0);
    signals.alignment(6, 0.06, 3.0);
    assert_eq!(buffered(&signals.late, cos), vec![(4, 2.0)]);
    assert_eq!(
        buffered(&signals.table, cos),
        vec![(3, 0.25), (4, 1.0), (5, 0.75), (6, 3.0)]
    );
}

#[test]
fn a_delayed_bursty_run_records_its_delays_bursts_and_present_estimates() {
    let dir = std::env::temp_dir().join(format!("aic-rec-delay-{}", std::process::id()));
    let path = dir.join("delayed.rrd");
    let links = crate::scenario::NetworkLinks {
        sensor: crate::network::bursty(0.8, 5),
        actuator: crate::link::LinkSpec::Delay {
            on_loss: Default::default(),
            delay_steps: 3,
            jitter_steps: 2,
        },
    };
    let mut run = crate::scenario::RunSpec::new("simo", 1.0, 1.0, 3)
        .with_links(links)
        .resolve()
        .unwrap();
    run.steps = 600;
    let mut rec = SimRecorder::new(&path, &run, "delayed").unwrap();
    let result = crate::sim::simulate_observed(&run, &mut rec).unwrap();
    let names = rec.names().clone();
    rec.finish(&result).unwrap();
    let written = timed_entities(&path);
    for entity in [
        names.links_sensor_delay(),
        names.links_actuator_delay(),
        names.links_sensor_burst(),
        names.tracking_present_estimate(0),
        names.tracking_present_estimate(1),
    ]
    .map(|id| id.key())
    {
        assert!(written.contains(&entity), "{entity} not in {written:?}");
    }
    assert!(result.links.sensor.lost > 0 && result.links.actuator.late > 0);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn every_run_dashboard_panel_shows_what_the_recorder_writes() {
    let dir = std::env::temp_dir().join(format!("aic-rec-panels-{}", std::process::id()));
    for scenario in crate::scenario::SCENARIO_NAMES {
        let path = dir.join(format!("{scenario}.rrd"));
        let mut run = crate::scenario::RunSpec::new(scenario, 0.8, 0.7, 3)
            .resolve()
            .unwrap();
        run.steps = 400;
        let mut rec = SimRecorder::new(&path, &run, scenario).unwrap();
        let result = crate::sim::simulate_observed(&run, &mut rec).unwrap();
        let dashboard = rec.names().dashboard();
        let names = rec.names().clone();
        rec.finish(&result).unwrap();
        let written = timed_entities(&path);
        assert!(written.len() > 20, "{scenario}: {written:?}");
        // The present-state estimate and the delays exist only with
        // delay (the delayed run's test looks for them); without loss
        // at the actuator, no command goes missing.
        let absent: Vec<String> = (0..names.states.len())
            .map(|i| names.tracking_present_estimate(i))
            .chain([
                names.links_sensor_delay(),
                names.links_actuator_delay(),
                names.links_command_missing(),
            ])
            .map(|id| id.key())
            .collect();
        let mut empty = panels_showing_nothing(&dashboard, &written);
        empty.retain(|e| !absent.iter().any(|a| e.ends_with(a.as_str())));
        assert!(empty.is_empty(), "{scenario}: {empty:?} of {written:?}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn every_sweep_dashboard_panel_shows_what_the_sweep_recorder_writes() {
    let dir = std::env::temp_dir().join(format!("aic-rec-sweep-{}", std::process::id()));
    let path = dir.join("sweep.rrd");
    let mut run = crate::scenario::RunSpec::new("simo", 0.8, 0.7, 3)
        .resolve()
        .unwrap();
    run.steps = 200;
    let mut metrics = crate::sim::simulate(&run).unwrap().metrics;
    // Every metric, the settle time too, has a panel.
    metrics.tracking.settle_s = Some(1.0);
    let mut rec = SweepRecorder::create(&path, "unit", "{}").unwrap();
    for (index, system) in crate::scenario::SCENARIO_NAMES.iter().enumerate() {
        rec.run(index, system, system, Some(&metrics)).unwrap();
    }
    rec.finish("| table |").unwrap();
    let written = timed_entities(&path);
    let empty = panels_showing_nothing(&dashboard::sweep_dashboard(), &written);
    assert!(empty.is_empty(), "{empty:?} of {written:?}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_sample_of_the_wrong_shape_is_refused_not_recorded() {
    let dir = std::env::temp_dir().join(format!("aic-rec-shape-{}", std::process::id()));
    let meta = RecordingMeta {
        run: "s".into(),
        scenario: "simo".into(),
        n_x: 2,
        n_u: 1,
        dt_s: 0.01,
        total_steps: 3,
        spec_json: "{}".into(),
        resolved_json: String::new(),
        kind: Default::default(),
    };
    let mut r = Recorder::create(&dir.join("s.rrd"), meta).unwrap();
    let short = TruthSample {
        step: 0,
        t_s: 0.0,
        x: &[1.0],
        x_d: &[0.5, 0.5],
        u_applied: &[0.1],
        sensor_dropped: false,
        actuator_dropped: false,
        command_missing: false,
        g: &[0.0, 1.0],
        sensor_lost: false,
        actuator_lost: false,
        sensor_delay_steps: 0,
        actuator_delay_steps: 0,
    };
    let err = r.truth(short).unwrap_err();
    assert!(
        matches!(
            err,
            RecordError::SampleShape {
                what: "x",
                expected: 2,
                found: 1,
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(r.truth_steps(), 0);
    assert_eq!(r.bad_payloads(), 1);
    assert_eq!(r.signals.table.len(), 0);
    assert!(r.signals.table.values.is_empty() && r.signals.table.present.is_empty());
    r.finish(&RunEnd {
        outcome: Outcome::Stopped,
        reason: None,
        steps: 0,
        metrics: None,
        stats: None,
        links: None,
    })
    .unwrap();
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn rerun_errors_keep_their_cause() {
    use std::error::Error as _;
    let err = app_id("").unwrap_err();
    assert!(err.to_string().contains("\"\""), "{err}");
    let cause = err.source().expect("a source");
    assert_eq!(cause.to_string(), "Application ID must not be empty");
}

#[test]
fn heat_ramp_ends_at_its_colours() {
    assert_eq!(heat(0.0), [68, 1, 84]);
    assert_eq!(heat(1.0), [253, 231, 37]);
    assert_eq!(heat(7.0), heat(1.0));
}

#[test]
fn a_recording_appears_only_when_finished() {
    let dir = std::env::temp_dir().join(format!("aic-rec-unit-{}", std::process::id()));
    let path = dir.join("r.rrd");
    let spec = crate::scenario::RunSpec::new("simo", 0.8, 0.7, 3);
    let mut run = spec.resolve().unwrap();
    run.steps = 2500;
    let mut rec = SimRecorder::new(&path, &run, "unit").unwrap();
    assert!(path.with_extension("rrd.part").exists());
    assert!(!path.exists());
    let result = crate::sim::simulate_observed(&run, &mut rec).unwrap();
    let written = rec.finish(&result).unwrap();
    assert_eq!(written.truth_steps, 2500);
    assert_eq!(written.controller_steps, 2500);
    assert_eq!(written.bad_payloads, 0);
    assert_eq!(written.path, path);
    assert!(path.exists() && !path.with_extension("rrd.part").exists());
    assert!(std::fs::metadata(&path).unwrap().len() > 10_000);
    std::fs::remove_dir_all(&dir).ok();
}

/// The messages of a file in order: each as its store's kind and, for
/// chunks, the chunk's id.
fn message_order(
    path: &Path,
) -> Vec<(
    rerun::external::re_log_types::StoreKind,
    Option<rerun::log::ChunkId>,
)> {
    use rerun::external::re_log_encoding::DecoderApp;
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    DecoderApp::decode_lazy(file)
        .map(|msg| {
            let msg = msg.unwrap();
            let chunk = match &msg {
                LogMsg::ArrowMsg(_, arrow) => {
                    Some(rerun::log::Chunk::from_arrow_msg(arrow).unwrap().id())
                }
                _ => None,
            };
            (msg.store_id().kind(), chunk)
        })
        .collect()
}

#[test]
fn the_blueprint_is_encoded_once_and_goes_first_in_every_recording() {
    use rerun::external::re_log_types::StoreKind;
    let dir = std::env::temp_dir().join(format!("aic-rec-bp-{}", std::process::id()));
    let mut run = crate::scenario::RunSpec::new("mimo", 0.8, 0.7, 3)
        .resolve()
        .unwrap();
    run.steps = 300;
    let mut orders = Vec::new();
    for name in ["a", "b"] {
        let path = dir.join(format!("{name}.rrd"));
        let mut rec = SimRecorder::new(&path, &run, name).unwrap();
        let result = crate::sim::simulate_observed(&run, &mut rec).unwrap();
        rec.finish(&result).unwrap();
        orders.push(message_order(&path));
    }
    for order in &orders {
        let blueprint = order
            .iter()
            .take_while(|(kind, _)| *kind == StoreKind::Blueprint)
            .count();
        assert!(blueprint > 50, "{blueprint} blueprint messages first");
        assert!(
            order[blueprint..]
                .iter()
                .all(|(kind, _)| *kind == StoreKind::Recording),
            "the recording follows the whole blueprint"
        );
    }
    let blueprint_chunks = |order: &[(StoreKind, Option<rerun::log::ChunkId>)]| -> Vec<_> {
        order
            .iter()
            .filter(|(kind, _)| *kind == StoreKind::Blueprint)
            .map(|(_, chunk)| *chunk)
            .collect()
    };
    assert_eq!(blueprint_chunks(&orders[0]), blueprint_chunks(&orders[1]));
    // The footer, the blueprint's part encoded once and the recording's
    // joined to it, indexes every chunk of both stores in file order.
    for (name, order) in ["a", "b"].iter().zip(&orders) {
        let file = std::fs::File::open(dir.join(format!("{name}.rrd"))).unwrap();
        let footer = tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap()
            .block_on(rerun::external::re_log_encoding::read_rrd_footer(&file))
            .unwrap()
            .expect("a footer");
        assert_eq!(footer.manifests.len(), 2, "{name}: one manifest per store");
        for (store_id, manifest) in &footer.manifests {
            let in_file: Vec<_> = order
                .iter()
                .filter(|(kind, _)| *kind == store_id.kind())
                .filter_map(|(_, chunk)| *chunk)
                .collect();
            assert!(!in_file.is_empty(), "{name}: {store_id:?}");
            let indexed: Vec<_> = manifest.col_chunk_id().unwrap().collect();
            assert_eq!(indexed, in_file, "{name}: {store_id:?}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_law_that_does_not_learn_gets_a_dashboard_without_learning_under_its_own_id() {
    use crate::control::{ControllerKind, KindName};
    let tabs = |names: &EntityNames| -> Vec<(String, Vec<String>)> {
        names
            .dashboard()
            .tabs
            .iter()
            .map(|t| {
                (
                    t.name.clone(),
                    t.panels.iter().map(|p| p.name().to_string()).collect(),
                )
            })
            .collect()
    };
    let aic = EntityNames::new("mimo", 2, 2);
    let held = EntityNames::new("mimo", 2, 2).with_kind(ControllerKind::AicHold.into());
    let pid = EntityNames::new("mimo", 2, 2).with_kind(ControllerKind::Pid.into());
    let served = EntityNames::new("mimo", 2, 2).with_kind(KindName::parse("my_mpc").unwrap());
    assert_eq!(aic.dashboard().application_id, "aic-cosim-mimo");
    assert_eq!(held.dashboard().application_id, "aic-cosim-mimo-aic_hold");
    assert_eq!(pid.dashboard().application_id, "aic-cosim-mimo-pid");
    assert_eq!(served.dashboard().application_id, "aic-cosim-mimo-my_mpc");
    assert_eq!(tabs(&held), tabs(&aic), "aic_hold learns as AIC does");
    for other in [&pid, &served] {
        let (shown, all) = (tabs(other), tabs(&aic));
        assert!(!shown.iter().any(|(t, _)| t == "Learning"), "{shown:?}");
        let panels: Vec<&String> = shown.iter().flat_map(|(_, p)| p).collect();
        assert!(
            !panels.iter().any(|p| p.contains("Value surface")),
            "{panels:?}"
        );
        assert!(
            panels.iter().any(|p| p.contains("Error trajectory")),
            "{panels:?}"
        );
        // Everything else is AIC's layout.
        assert_eq!(shown[0], all[0]);
        assert_eq!(shown[1], all[1]);
        assert_eq!(shown.last(), all.last());
    }
}

#[test]
fn a_blueprint_after_the_data_is_refused() {
    let dir = std::env::temp_dir().join(format!("aic-rec-bp-late-{}", std::process::id()));
    let path = dir.join("late.rrd");
    let mut rec = open_rrd(&path, "aic-unit", "late").unwrap();
    rec.log_static("note", &TextLog::new("first")).unwrap();
    let dashboard = EntityNames::new("simo", 2, 1).dashboard();
    let err = write_blueprint(&mut rec, &dashboard).unwrap_err();
    assert!(
        matches!(err, RecordError::BlueprintNotFirst { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("late.rrd.part"), "{err}");
    rec.close(&path).unwrap();
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn alignment_pairs_steps_whatever_the_order() {
    let dir = std::env::temp_dir().join(format!("aic-rec-align-{}", std::process::id()));
    let meta = RecordingMeta {
        run: "a".into(),
        scenario: "simo".into(),
        n_x: 2,
        n_u: 1,
        dt_s: 0.01,
        total_steps: 3,
        spec_json: "{}".into(),
        resolved_json: String::new(),
        kind: Default::default(),
    };
    let mut r = Recorder::create(&dir.join("a.rrd"), meta).unwrap();
    let g = [0.0, 1.0];
    let truth = |step| TruthSample {
        step,
        t_s: step as f64 * 0.01,
        x: &[1.0, 2.0],
        x_d: &[0.5, 0.5],
        u_applied: &[0.1],
        sensor_dropped: step == 1,
        actuator_dropped: false,
        command_missing: false,
        g: &g,
        sensor_lost: step == 1,
        actuator_lost: false,
        sensor_delay_steps: 0,
        actuator_delay_steps: 0,
    };
    let tel = |g_hat: &'static [f64]| Telemetry {
        x_s: &[1.0, 2.0],
        x_d: &[0.5, 0.5],
        e: &[0.5, 1.5],
        u: &[0.1],
        estimated: false,
        td_error: 0.0,
        value: 1.0,
        actor_objective: 0.0,
        actor_gradient_mean: 0.0,
        identifier_error: &[0.0, 0.0],
        identifier_updated: true,
        critic_weights: &[1.0, 0.0, 1.0],
        g_hat,
        x_hat_next: &[],
        sample_age_steps: 0,
        x_present: &[],
    };
    r.controller(0, 0.0, &tel(&[0.0, 2.0])).unwrap();
    r.truth(truth(0)).unwrap();
    r.truth(truth(1)).unwrap();
    r.truth(truth(1)).unwrap(); // a repeat is ignored
    r.controller(1, 0.01, &tel(&[1.0, 1.0])).unwrap();
    assert_eq!(r.truth_steps(), 2);
    let cosines = buffered(&r.signals.table, r.signals.layout.alignment());
    assert_eq!(cosines.len(), 2);
    assert_eq!(cosines[0], (0, 1.0));
    assert_eq!(cosines[1].0, 1);
    assert!((cosines[1].1 - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-15);
    r.finish(&RunEnd {
        outcome: Outcome::Stopped,
        reason: None,
        steps: 2,
        metrics: None,
        stats: None,
        links: None,
    })
    .unwrap();
    std::fs::remove_dir_all(&dir).ok();
}

/// A synchronous machine's summary and final scalars are in its own terms:
/// frequency error, RoCoF, time in band, angle error, synchronism; no NRMSE
/// or PCC of its constant reference.
#[test]
fn a_vsm_run_is_summarised_in_its_own_terms() {
    let mut spec = crate::scenario::RunSpec::new("vsm", 0.8, 0.7, 2);
    spec.duration = Some(1.0);
    let run = crate::sim::simulate(&spec.resolve().unwrap()).unwrap();
    let v = run.metrics.vsm.expect("a vsm run has the machine's terms");
    let meta = RecordingMeta {
        run: "v".into(),
        scenario: "vsm".into(),
        n_x: 2,
        n_u: 1,
        dt_s: 0.001,
        total_steps: 1000,
        spec_json: "{}".into(),
        resolved_json: String::new(),
        kind: Default::default(),
    };
    let end = RunEnd {
        outcome: Outcome::Finished,
        reason: None,
        steps: 1000,
        metrics: Some(run.metrics),
        stats: None,
        links: None,
    };
    let recorded = summary::Recorded {
        truth_steps: 1000,
        controller_steps: 1000,
        bad_payloads: 0,
    };
    let text = summary::end_text(&meta, &end, recorded);
    for needle in [
        format!("| {:.4} | {:.4} |", v.max_dev_hz, v.final_dev_hz),
        format!("RoCoF max {:.3} Hz/s", v.rocof_max_hz_s),
        format!("{:.1} % of the run", 100.0 * v.in_band_share),
        format!(
            "| {:.4} | {:.4} |",
            v.angle_err_max_rad, v.angle_err_final_rad
        ),
    ] {
        assert!(text.contains(&needle), "{needle} not in {text}");
    }
    assert!(text.contains("synchronism"), "{text}");
    assert!(!text.contains("NRMSE") && !text.contains("PCC"), "{text}");
    let names: Vec<&str> = run_metric_scalars(&run.metrics)
        .iter()
        .map(|(n, _)| *n)
        .collect();
    assert!(names.contains(&"rocof_max_hz_s") && names.contains(&"lost_sync"));
    assert!(!names
        .iter()
        .any(|n| n.contains("nrmse") || n.contains("pcc")));
    // A tracking run keeps the paper's figures.
    let mut spec = crate::scenario::RunSpec::new("simo", 1.0, 1.0, 0);
    spec.duration = Some(0.5);
    let simo = crate::sim::simulate(&spec.resolve().unwrap()).unwrap();
    assert!(simo.metrics.vsm.is_none());
    let end = RunEnd {
        metrics: Some(simo.metrics),
        ..end
    };
    assert!(summary::end_text(&meta, &end, recorded).contains("| PCTE |"));
}
