//! The comparison's grid, its pairing by seed and what a lost command does.

use super::*;
use crate::control::ControllerKind;

fn run(
    system: &str,
    links: NetworkLinks,
    on_loss: OnLoss,
    kind: ControllerKind,
    seed: u64,
) -> crate::sim::RunResult {
    let spec = compare_spec(system, links, on_loss, kind, seed);
    PlantCatalog::presets().simulate(&spec).unwrap().1
}

#[test]
fn every_controller_meets_the_same_losses_delays_and_start_for_a_seed() {
    // Common random numbers: the drop flags of two controllers' runs of one
    // seed are equal step by step, on Bernoulli, bursty and delayed links.
    let networks = compare_networks();
    for network in [&networks[4], &networks[5], &networks[6]] {
        for system in ["simo", "vsm"] {
            let reference = run(system, network.links, OnLoss::Hold, ControllerKind::Aic, 3);
            let tr = &reference.trajectory;
            assert!(tr.sensor_dropped.iter().any(|d| *d), "{}", network.name);
            for kind in controllers_for(system, &[]) {
                let other = run(system, network.links, OnLoss::Hold, kind, 3).trajectory;
                let steps = other.steps().min(tr.steps());
                assert!(steps > 100, "{kind} on {system} ran {steps} steps");
                assert_eq!(
                    other.sensor_dropped[..steps],
                    tr.sensor_dropped[..steps],
                    "{kind} on {system}, {}",
                    network.name
                );
                assert_eq!(
                    other.actuator_dropped[..steps],
                    tr.actuator_dropped[..steps],
                    "{kind} on {system}, {}",
                    network.name
                );
                assert_eq!(other.x[..tr.n_x], tr.x[..tr.n_x], "{kind}: initial state");
            }
        }
    }
}

#[test]
fn a_held_command_is_the_last_one_applied_and_zero_is_zero() {
    let links = NetworkLinks::bernoulli(1.0, 0.7);
    for on_loss in [OnLoss::Zero, OnLoss::Hold] {
        let tr = run("simo", links, on_loss, ControllerKind::Aic, 1).trajectory;
        let mut checked = 0;
        for k in 1..tr.steps() {
            if tr.actuator_dropped[k] {
                let expected = match on_loss {
                    OnLoss::Zero => 0.0,
                    OnLoss::Hold => tr.u_applied[k - 1],
                };
                assert_eq!(tr.u_applied[k], expected, "{on_loss:?} at step {k}");
                checked += 1;
            } else {
                assert_eq!(tr.u_applied[k], tr.u[k], "a delivered command is applied");
            }
        }
        assert!(checked > 100, "{checked} drops");
    }
}

#[test]
fn on_loss_is_only_the_actuators_and_is_named_when_wrong() {
    let spec: Result<RunSpec, _> = serde_json::from_str(
        r#"{"scenario":"simo","links":{"actuator":{"model":"bernoulli","gamma":0.7,"on_loss":"keep"}}}"#,
    );
    assert!(spec.unwrap_err().to_string().contains("keep"));
    let spec: RunSpec = serde_json::from_str(
        r#"{"scenario":"simo","links":{"sensor":{"model":"bernoulli","gamma":0.7,"on_loss":"hold"}}}"#,
    )
    .unwrap();
    assert_eq!(spec.resolve().unwrap_err().field, "links.sensor.on_loss");
    // The paper's `zero` is the default and is not written out.
    let json = serde_json::to_string(&LinkSpec::bernoulli(0.7)).unwrap();
    assert!(!json.contains("on_loss"), "{json}");
}

#[test]
fn a_baseline_refuses_aics_parameters_and_the_droop_law_other_plants() {
    let spec: RunSpec =
        serde_json::from_str(r#"{"scenario":"simo","controller":{"kind":"pid","eta_critic":1.0}}"#)
            .unwrap();
    let e = spec.resolve().unwrap_err();
    assert_eq!(e.field, "controller.eta_critic");
    assert!(e.reason.contains("pid"), "{}", e.reason);
    let spec: RunSpec =
        serde_json::from_str(r#"{"scenario":"simo","controller":{"kind":"pid","q":[2,1]}}"#)
            .unwrap();
    assert_eq!(spec.resolve().unwrap().kind, ControllerKind::Pid.into());
    let spec: RunSpec =
        serde_json::from_str(r#"{"scenario":"mimo","controller":{"kind":"vsm_droop"}}"#).unwrap();
    assert_eq!(spec.resolve().unwrap_err().field, "controller.kind");
}

#[test]
fn without_a_lost_sample_the_hold_ablation_is_aic_bit_for_bit() {
    for on_loss in [OnLoss::Zero, OnLoss::Hold] {
        let links = NetworkLinks::bernoulli(1.0, 0.8);
        let aic = run("mimo", links, on_loss, ControllerKind::Aic, 4);
        let hold = run("mimo", links, on_loss, ControllerKind::AicHold, 4);
        assert_eq!(aic.trajectory, hold.trajectory);
    }
    // With lost samples it is not.
    let links = NetworkLinks::bernoulli(0.8, 1.0);
    let aic = run("mimo", links, OnLoss::Zero, ControllerKind::Aic, 4);
    let hold = run("mimo", links, OnLoss::Zero, ControllerKind::AicHold, 4);
    assert_ne!(aic.trajectory.u, hold.trajectory.u);
}

#[test]
fn an_aic_run_named_aic_is_the_run_without_a_kind() {
    let plain = run(
        "simo",
        NetworkLinks::bernoulli(0.9, 0.9),
        OnLoss::Zero,
        ControllerKind::Aic,
        2,
    );
    let mut spec = RunSpec::new("simo", 0.9, 0.9, 2);
    spec.controller = Some(ControllerOverrides {
        kind: Some(ControllerKind::Aic.into()),
        ..Default::default()
    });
    let named = crate::sim::simulate(&spec.resolve().unwrap()).unwrap();
    assert_eq!(named.trajectory, plain.trajectory);
}

#[test]
fn a_small_comparison_pairs_every_controller_with_aic() {
    let mut options = CompareOptions::new(2, 2);
    options.controllers = vec![ControllerKind::Aic, ControllerKind::AicHold];
    let report = run_compare(&options, &|_, _| {}).unwrap();
    // 3 systems × (5 pairs + burst + delay) networks; `hold` only where a
    // command can be lost (the 3 pairs with γ̄_c < 1 and the burst): 11
    // cells of 2 controllers, 2 seeds each, but `aic_hold` is AIC's run
    // where no sample is lost ((1, 1) and (1, 0.8) twice): 3 cells fewer.
    assert_eq!(report.systems.len(), 3);
    assert_eq!(report.runs, 3 * (11 * 2 - 3) * 2);
    for system in &report.systems {
        assert_eq!(system.cells.len(), 22, "{}", system.name);
        for cell in &system.cells {
            assert_eq!(cell.runs, 2);
            assert_eq!(cell.score.len(), 2);
            assert_eq!(
                cell.versus_aic.is_some(),
                cell.controller != ControllerKind::Aic
            );
        }
        assert_eq!(system.score == "final_dev_hz", system.name == "vsm");
    }
    // Over the bursty network AIC and its hold ablation see the same losses
    // but act differently.
    let simo = &report.systems[0];
    let burst = |c| {
        simo.cells
            .iter()
            .find(|x| {
                x.network.starts_with("burst") && x.controller == c && x.on_loss == OnLoss::Zero
            })
            .unwrap()
    };
    assert_ne!(
        burst(ControllerKind::Aic).score,
        burst(ControllerKind::AicHold).score
    );
    // A cell's interval does not depend on what else the grid runs.
    let mut simo_only = options.clone();
    simo_only.systems = vec!["simo".into()];
    let alone = run_compare(&simo_only, &|_, _| {}).unwrap();
    assert_eq!(
        serde_json::to_value(&alone.systems[0]).unwrap(),
        serde_json::to_value(simo).unwrap()
    );
    // The same options give the same report, bootstrap included.
    let again = run_compare(&options, &|_, _| {}).unwrap();
    assert_eq!(
        serde_json::to_value(&again.systems).unwrap(),
        serde_json::to_value(&report.systems).unwrap()
    );
}

#[test]
fn the_network_grid_is_aic_networks_conditions_with_compensation_on() {
    let networks = CompareGrid::Network.networks();
    let names: Vec<&str> = networks.iter().map(|n| n.name.as_str()).collect();
    for name in ["burst (0.8, 0.7)", "delay 50", "delay 20 + jitter 10"] {
        assert!(names.contains(&name), "{name} in {names:?}");
    }
    assert!(names.iter().all(|n| !n.contains("comp")), "{names:?}");
    let mut unique = names.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), names.len());
    // One system, one controller, one seed: the grid's cells and nothing more.
    let mut options = CompareOptions::new(1, 2);
    options.systems = vec!["vsm".into()];
    options.controllers = vec![ControllerKind::VsmDroop];
    options.on_loss = vec![OnLoss::Zero];
    options.networks = CompareGrid::Network;
    let report = run_compare(&options, &|_, _| {}).unwrap();
    assert_eq!(report.runs, networks.len());
    assert_eq!(report.systems[0].cells.len(), networks.len());
    let cell = &report.systems[0].cells[0];
    assert_eq!(cell.score_max, cell.score[0]);
    options.systems = vec!["pendulum_on_mars".into()];
    let e = run_compare(&options, &|_, _| {}).unwrap_err().to_string();
    assert!(e.contains("pendulum_on_mars"), "{e}");
}

#[test]
fn a_diverged_run_scores_below_every_run_that_finished() {
    let figure = |finished, score| RunFigures {
        finished,
        score,
        ote_nrmse: 0.0,
        ote_pcc: 0.0,
        pcte_nrmse: 0.0,
        pcte_pcc: 0.0,
        settle_s: 0.0,
        effort: 0.0,
        vsm: None,
    };
    let job = |system, network| Job {
        system,
        network,
        on_loss: OnLoss::Zero,
        controller: ControllerKind::Pid,
        seed: 0,
    };
    let jobs = [job(0, 0), job(0, 0), job(0, 0), job(0, 1), job(1, 0)];
    // On system 0, network 0 a run finished at 2.97: a diverged run there
    // scores 2.97, not the 1 it would below that; elsewhere the floor is 1.
    let mut figures = [
        figure(true, 2.97),
        figure(false, 0.2),
        figure(false, f64::NAN),
        figure(false, 0.3),
        figure(true, 0.01),
    ];
    score_diverged_runs_last(&jobs, &mut figures);
    let scores: Vec<f64> = figures.iter().map(|f| f.score).collect();
    assert_eq!(scores, [2.97, 2.97, 2.97, 1.0, 0.01]);
}
