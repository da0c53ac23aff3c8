//! Finite-difference checks of every gradient the controller follows, and the
//! model-free property.

use super::*;
use crate::reference::SignalSpec;
use crate::rng::{stream, Stream};

fn config(n_x: usize, n_u: usize) -> AicConfig {
    AicConfig {
        n_x,
        n_u,
        actor_hidden: 5,
        identifier_hidden: 4,
        dt_s: 0.05,
        a_c: (0..n_x).map(|j| -1.0 - 0.5 * j as f64).collect(),
        q: (0..n_x).map(|j| 0.5 + j as f64).collect(),
        r: (0..n_u).map(|i| 0.1 + 0.2 * i as f64).collect(),
        gamma_s: 0.9,
        gamma_c: 0.7,
        eta_actor_w: 1.0,
        eta_actor_v: 1.0,
        eta_identifier_w: 1.0,
        eta_identifier_v: 1.0,
        eta_critic: 1.0,
        rho: 0.01,
        init_actor_w: 0.8,
        init_actor_v: 0.9,
        init_identifier_w: 0.8,
        init_identifier_v: 0.9,
        init_critic_diag: (0..n_x).map(|j| 1.0 + j as f64).collect(),
        actor_normalized: false,
        identifier_origin: (0..n_x).map(|j| 0.1 * j as f64).collect(),
        actor_bias: true,
        identifier_bias: true,
        u_max: Some(UMax::One(50.0)),
        preview: None,
        saturation_release: false,
        actor_input_scale: vec![],
        identifier_input_scale: vec![],
        command_scale_tracking_s: 0.0,
        delay_compensation: true,
        actuator_delay_steps: 0,
        delay_detune_s: crate::aic::DEFAULT_DELAY_DETUNE_S,
        integral_rate: vec![],
        detune_with_fresh_share: false,
        hold_on_loss: false,
    }
}

fn controller(n_x: usize, n_u: usize) -> Controller {
    let reference = ReferenceSpec::new(
        (0..n_x)
            .map(|j| SignalSpec::sin(1.0, 1.0 + j as f64, 0.3))
            .collect(),
    );
    let mut c = Controller::new(
        config(n_x, n_u),
        reference,
        &mut stream(11, Stream::ControllerWeights),
    )
    .unwrap();
    // A critic with cross terms, so that every path of ∇V̂ is exercised.
    for (k, w) in c.critic.w.iter_mut().enumerate() {
        *w += 0.3 * k as f64 - 0.2;
    }
    detune(&mut c);
    c
}

/// A command weight other than the configured `R`, as under delay
/// ([`AicConfig::delay_detune_s`]): the gradients must use the one in force.
fn detune(c: &mut Controller) {
    for (i, r) in c.ws.command_weight.iter_mut().enumerate() {
        *r *= 1.7 + 0.4 * i as f64;
    }
}

fn set_state(c: &mut Controller, x: &[f64]) {
    c.ws.x_s.as_mut_slice().copy_from_slice(x);
}

const H: f64 = 1e-6;

fn assert_close(fd: f64, an: f64, what: &str) {
    let tol = 1e-7 * (1.0 + an.abs());
    assert!(
        (fd - an).abs() < tol,
        "{what}: finite difference {fd} vs analytic {an}"
    );
}

/// ∂J_a/∂Ŵ_a and ∂J_a/∂V̂_a against central differences of the actor objective.
#[test]
fn actor_gradient_matches_finite_difference() {
    for (n_x, n_u) in [(2, 1), (2, 2), (3, 2)] {
        let mut c = controller(n_x, n_u);
        let x: Vec<f64> = (0..n_x).map(|j| 0.4 - 0.3 * j as f64).collect();
        let t = 0.37;
        set_state(&mut c, &x);
        c.forward(t);
        c.actor_gradient();
        let (gw, gv) = (c.ws.grad_actor_w.clone(), c.ws.grad_actor_v.clone());
        let objective = |c: &Controller| {
            let mut c = c.clone();
            c.forward(t);
            c.actor_objective
        };
        for idx in 0..gw.len() {
            let (mut p, mut m) = (c.clone(), c.clone());
            p.actor.w[idx] += H;
            m.actor.w[idx] -= H;
            assert_close(
                (objective(&p) - objective(&m)) / (2.0 * H),
                gw[idx],
                "∂J/∂W_a",
            );
        }
        for idx in 0..gv.len() {
            let (mut p, mut m) = (c.clone(), c.clone());
            p.actor.v[idx] += H;
            m.actor.v[idx] -= H;
            assert_close(
                (objective(&p) - objective(&m)) / (2.0 * H),
                gv[idx],
                "∂J/∂V_a",
            );
        }
    }
}

/// `ĝ = ∂F̂/∂u` against central differences of the identifier output.
#[test]
fn identifier_input_gradient_matches_finite_difference() {
    let mut c = controller(3, 2);
    set_state(&mut c, &[0.2, -0.5, 0.9]);
    c.forward(0.1);
    let g_hat = c.ws.g_hat.clone();
    let xbar = c.ws.xbar_u.clone();
    for i in 0..2 {
        let (mut p, mut m) = (xbar.clone(), xbar.clone());
        p[3 + i] += H;
        m[3 + i] -= H;
        let (mut pp, mut pm) = (MlpPass::new(4, 3), MlpPass::new(4, 3));
        c.identifier.forward(&p, &mut pp);
        c.identifier.forward(&m, &mut pm);
        for j in 0..3 {
            assert_close(
                (pp.output[j] - pm.output[j]) / (2.0 * H),
                g_hat[(j, i)],
                "ĝ",
            );
        }
    }
}

/// The identifier loss `L = ½ x̃ᵀ diag(−1/(a Δt)) x̃` of the expected
/// prediction, and its gradient with respect to `Ŵ_i`, `V̂_i`.
#[test]
fn identifier_gradient_matches_finite_difference() {
    let mut c = controller(2, 2);
    let t = 0.2;
    set_state(&mut c, &[0.3, -0.6]);
    c.forward(t);
    let x_next = [0.35, -0.52];
    let loss = |c: &Controller| {
        let mut c = c.clone();
        c.forward(t);
        let g = c.config.gamma_c;
        (0..2)
            .map(|j| {
                let x_hat = g * c.ws.x_hat_u[j] + (1.0 - g) * c.ws.x_hat_0[j];
                let x_tilde = x_next[j] - x_hat;
                0.5 * x_tilde * x_tilde * (-1.0 / (c.config.a_c[j] * c.config.dt_s))
            })
            .sum::<f64>()
    };
    let g = c.config.gamma_c;
    for j in 0..2 {
        c.ws.x_tilde[j] = x_next[j] - (g * c.ws.x_hat_u[j] + (1.0 - g) * c.ws.x_hat_0[j]);
    }
    c.identifier_gradient();
    let (gw, gv) = (c.ws.grad_id_w.clone(), c.ws.grad_id_v.clone());
    for idx in 0..gw.len() {
        let (mut p, mut m) = (c.clone(), c.clone());
        p.identifier.w[idx] += H;
        m.identifier.w[idx] -= H;
        assert_close((loss(&p) - loss(&m)) / (2.0 * H), gw[idx], "∂L/∂W_i");
    }
    // The u-columns of V̂_i move û's branch only through its input; the
    // x-columns move both branches.
    for idx in 0..gv.len() {
        let (mut p, mut m) = (c.clone(), c.clone());
        p.identifier.v[idx] += H;
        m.identifier.v[idx] -= H;
        assert_close((loss(&p) - loss(&m)) / (2.0 * H), gv[idx], "∂L/∂V_i");
    }
}

/// The critic's TD step is the semi-gradient of ½δ²: `−δ ∂V̂(ê)/∂Ŵ_c = −δ Ψ(ê)`.
#[test]
fn critic_step_is_the_td_semi_gradient() {
    let mut c = controller(2, 1);
    set_state(&mut c, &[0.7, -0.1]);
    c.forward(0.5);
    let delta = c.td_error;
    let before = c.critic.w.clone();
    let e = c.ws.e.clone();
    // Finite difference of V̂(ê) in the weights, the term the semi-gradient keeps.
    let mut fd = DVector::zeros(3);
    for k in 0..3 {
        let (mut p, mut m) = (c.critic.clone(), c.critic.clone());
        p.w[k] += H;
        m.w[k] -= H;
        fd[k] = (p.value(&e) - m.value(&e)) / (2.0 * H);
    }
    // Run the actual update through `step`'s code path.
    critic::basis(&c.ws.e, &mut c.ws.psi);
    c.critic.w.axpy(c.config.eta_critic * delta, &c.ws.psi, 1.0);
    let moved = &c.critic.w - &before;
    for k in 0..3 {
        assert_close(moved[k], c.config.eta_critic * delta * fd[k], "ΔŴ_c");
    }
}

/// A step that descends J_a lowers it (the signs are those of descent).
#[test]
fn actor_step_descends_its_objective() {
    let mut c = controller(2, 1);
    set_state(&mut c, &[1.0, -0.4]);
    c.forward(0.0);
    let before = c.actor_objective;
    c.actor_gradient();
    let eta = 1e-2;
    axpy(&mut c.actor.w, -eta, &c.ws.grad_actor_w, 1.0);
    axpy(&mut c.actor.v, -eta, &c.ws.grad_actor_v, 1.0);
    c.forward(0.0);
    assert!(
        c.actor_objective < before,
        "{} ≥ {before}",
        c.actor_objective
    );
}

#[test]
fn lost_samples_use_the_prediction_and_do_not_train_the_identifier() {
    let mut c = controller(2, 1);
    c.step(0.0, Some(&[0.1, 0.2]));
    let predicted = c.ws.x_hat_next.clone();
    let id_before = c.identifier.clone();
    c.step(0.05, None);
    let tel = c.telemetry();
    assert!(tel.estimated && !tel.identifier_updated);
    assert_eq!(tel.x_s, predicted.as_slice());
    assert_eq!(c.identifier, id_before);
    c.step(0.1, Some(&[0.1, 0.3]));
    assert!(c.telemetry().identifier_updated);
    assert_ne!(c.identifier, id_before);
}

#[test]
fn malformed_samples_count_as_lost() {
    let mut c = controller(2, 1);
    c.step(0.0, Some(&[0.1, 0.2, 0.3]));
    assert!(c.telemetry().estimated);
    c.step(0.05, Some(&[f64::NAN, 0.2]));
    assert!(c.telemetry().estimated);
}

#[test]
fn config_errors_name_the_field() {
    let mut cfg = config(2, 1);
    cfg.a_c = vec![-1.0, 0.0];
    assert_eq!(cfg.validate().unwrap_err().field, "a_c");
    let mut cfg = config(2, 1);
    cfg.r = vec![];
    assert_eq!(cfg.validate().unwrap_err().field, "r");
    let mut cfg = config(2, 1);
    cfg.gamma_c = 1.1;
    assert_eq!(cfg.validate().unwrap_err().field, "gamma_c");
    let mut cfg = config(2, 1);
    cfg.preview = Some(Preview {
        horizon_s: 0.2,
        steps: 2,
        riccati_rate: -1.0,
        plant_cycles: 0.0,
        per_dead_time: 0.0,
    });
    assert_eq!(cfg.validate().unwrap_err().field, "preview.riccati_rate");
    for tau in [-0.1, f64::NAN, 61.0] {
        let mut cfg = config(2, 1);
        cfg.delay_detune_s = tau;
        assert_eq!(cfg.validate().unwrap_err().field, "delay_detune_s");
    }
}

/// The identifier's gradient for a sample that arrived late, taken against
/// the prediction from an older state and the input applied then (not the
/// cached passes of the last step): central differences of its loss.
#[test]
fn late_sample_identifier_gradient_matches_finite_difference() {
    let mut c = controller(2, 2);
    // Caches of a step at some other state, which the late gradient must not use.
    set_state(&mut c, &[-0.4, 0.9]);
    c.forward(0.7);
    let (x_before, u_before, x_late) = ([0.3, -0.6], [1.5, -0.7], [0.35, -0.52]);
    let loss = |c: &Controller| {
        let mut c = c.clone();
        c.ws.roll_x.as_mut_slice().copy_from_slice(&x_before);
        c.ws.roll_u.as_mut_slice().copy_from_slice(&u_before);
        c.identifier_branches();
        let g = c.config.gamma_c;
        (0..2)
            .map(|j| {
                let x_hat = g * c.ws.x_hat_u[j] + (1.0 - g) * c.ws.x_hat_0[j];
                let x_tilde = x_late[j] - x_hat;
                0.5 * x_tilde * x_tilde * (-1.0 / (c.config.a_c[j] * c.config.dt_s))
            })
            .sum::<f64>()
    };
    c.ws.roll_x.as_mut_slice().copy_from_slice(&x_before);
    c.ws.roll_u.as_mut_slice().copy_from_slice(&u_before);
    c.late_identifier_gradient(&x_late);
    let (gw, gv) = (c.ws.grad_id_w.clone(), c.ws.grad_id_v.clone());
    assert!(gw.norm() > 1e-6 && gv.norm() > 1e-6);
    for idx in 0..gw.len() {
        let (mut p, mut m) = (c.clone(), c.clone());
        p.identifier.w[idx] += H;
        m.identifier.w[idx] -= H;
        assert_close((loss(&p) - loss(&m)) / (2.0 * H), gw[idx], "late ∂L/∂W_i");
    }
    for idx in 0..gv.len() {
        let (mut p, mut m) = (c.clone(), c.clone());
        p.identifier.v[idx] += H;
        m.identifier.v[idx] -= H;
        assert_close((loss(&p) - loss(&m)) / (2.0 * H), gv[idx], "late ∂L/∂V_i");
    }
}

/// Samples measured at the present step take the controller's one path
/// whether delay compensation is on or off: the same commands to the bit.
#[test]
fn without_delay_compensation_changes_nothing() {
    let mut on = controller(2, 1);
    let mut off_config = on.config.clone();
    off_config.delay_compensation = false;
    let mut off = Controller::new(
        off_config,
        on.reference.clone(),
        &mut stream(11, Stream::ControllerWeights),
    )
    .unwrap();
    off.critic = on.critic.clone();
    for k in 0..300 {
        let t = k as f64 * 0.05;
        let x = [0.5 * (0.3 * t).sin(), 0.2 * t.cos()];
        let sample = (k % 4 != 1).then_some(&x[..]);
        let a = on.step(t, sample).to_vec();
        let b = off.step(t, sample).to_vec();
        assert_eq!(a, b, "step {k}");
    }
}

/// A late sample is rolled forward with the identifier through the commands
/// applied since (sent `actuator_delay_steps` before), to the step the new
/// command acts on; an older or stale one counts as lost.
#[test]
fn late_samples_are_rolled_forward_and_stale_ones_are_lost() {
    let mut config = config(2, 1);
    // No learning in the identifier, so a roll by hand sees the same weights.
    config.eta_identifier_w = 0.0;
    config.eta_identifier_v = 0.0;
    config.rho = 0.0;
    config.actuator_delay_steps = 2;
    let reference = ReferenceSpec::new(vec![SignalSpec::sin(1.0, 1.0, 0.3); 2]);
    let mut c =
        Controller::new(config, reference, &mut stream(5, Stream::ControllerWeights)).unwrap();
    let dt = c.config.dt_s;
    let mut sent = Vec::new();
    for k in 0..6 {
        sent.push(c.step(k as f64 * dt, None)[0]);
    }
    // At step 6, the state measured at step 3.
    let x3 = [0.2, -0.1];
    let mut by_hand = c.clone();
    sent.push(
        c.step_sample(
            6.0 * dt,
            Some(Sample {
                x: &x3,
                age_steps: 3,
            }),
        )[0],
    );
    let mut x = x3.to_vec();
    let g = by_hand.config.gamma_c;
    let mut present = Vec::new();
    // From step 3 to the acting step 6 + 2, with the command sent 2 steps before each.
    for step in 3..8usize {
        if step == 6 {
            present = x.clone();
        }
        let applied = if step >= 2 { sent[step - 2] } else { 0.0 };
        by_hand.ws.roll_x.as_mut_slice().copy_from_slice(&x);
        by_hand.ws.roll_u[0] = applied;
        by_hand.identifier_branches();
        for j in 0..2 {
            x[j] = g * by_hand.ws.x_hat_u[j] + (1.0 - g) * by_hand.ws.x_hat_0[j];
        }
    }
    let tel = c.telemetry();
    assert_eq!(tel.x_s, &x[..]);
    assert_eq!(tel.x_present, &present[..]);
    assert_eq!(tel.sample_age_steps, 3);
    assert!(!tel.estimated);
    // A sample measured before the one used (step 2 < 3) is stale: lost.
    c.step_sample(
        7.0 * dt,
        Some(Sample {
            x: &[9.0, 9.0],
            age_steps: 5,
        }),
    );
    let tel = c.telemetry();
    assert!(tel.estimated && !tel.identifier_updated);
    // So is one older than the controller's steps, or beyond the longest delay.
    for age_steps in [9, MAX_SAMPLE_AGE_STEPS + 1] {
        c.step_sample(
            8.0 * dt,
            Some(Sample {
                x: &[9.0, 9.0],
                age_steps,
            }),
        );
        assert!(c.telemetry().estimated, "age {age_steps}");
    }
}

/// The default controller's terms: inputs divided by their scales, a bound
/// per input with its release, and the identifier's look-ahead.
fn scaled_controller(n_x: usize, n_u: usize) -> Controller {
    let mut config = config(n_x, n_u);
    config.actor_input_scale = (0..n_x).map(|j| 0.5 + 0.7 * j as f64).collect();
    config.identifier_input_scale = (0..n_x + n_u).map(|k| 0.8 + 0.4 * k as f64).collect();
    config.u_max = Some(UMax::PerInput((0..n_u).map(|i| 40.0 + i as f64).collect()));
    config.saturation_release = true;
    config.preview = Some(Preview {
        horizon_s: 0.3,
        steps: 3,
        riccati_rate: 0.0,
        plant_cycles: 0.0,
        per_dead_time: 0.0,
    });
    let reference = ReferenceSpec::new(
        (0..n_x)
            .map(|j| SignalSpec::sin(1.0, 1.0 + j as f64, 0.3))
            .collect(),
    );
    let mut c = Controller::new(
        config,
        reference,
        &mut stream(11, Stream::ControllerWeights),
    )
    .unwrap();
    for (k, w) in c.critic.w.iter_mut().enumerate() {
        *w += 0.3 * k as f64 - 0.2;
    }
    detune(&mut c);
    c
}

/// ∂J_a/∂Ŵ_a and ∂J_a/∂V̂_a with the look-ahead and the input scales, against
/// central differences of the whole objective (one-step part and preview).
#[test]
fn actor_gradient_with_preview_and_scales_matches_finite_difference() {
    for (n_x, n_u, riccati_rate, plant_cycles) in [
        (2, 1, 0.0, 0.0),
        (2, 2, 0.0, 0.0),
        (3, 2, 0.0, 0.0),
        (4, 2, 0.0, 0.0),
        (2, 1, 0.5, 0.0),
        (3, 2, 0.5, 0.0),
        (2, 1, 0.5, 0.05),
        (3, 2, 0.0, 0.05),
    ] {
        let mut c = scaled_controller(n_x, n_u);
        // With the Riccati critic the preview drops its command cost.
        c.config.preview.as_mut().unwrap().riccati_rate = riccati_rate;
        let x: Vec<f64> = (0..n_x).map(|j| 0.4 - 0.3 * j as f64).collect();
        let t = 0.37;
        set_state(&mut c, &x);
        c.forward(t);
        if plant_cycles > 0.0 {
            // The horizon the identifier's rate sets, held for the differences.
            c.config.preview.as_mut().unwrap().plant_cycles = plant_cycles;
            c.plant_rate = Some(super::timescale::PlantRate::new(n_x));
            for _ in 0..50 {
                c.track_plant_rate();
            }
            let live = c.preview_in_force().unwrap().horizon_s;
            assert!(live < 0.3, "the plant's rate shortens the horizon: {live}");
            c.forward(t);
        }
        assert!(c.ws.prev_d.norm() > 1e-6, "the preview sees the command");
        c.actor_gradient();
        let (gw, gv) = (c.ws.grad_actor_w.clone(), c.ws.grad_actor_v.clone());
        let objective = |c: &Controller| {
            let mut c = c.clone();
            c.forward(t);
            c.actor_objective
        };
        for idx in 0..gw.len() {
            let (mut p, mut m) = (c.clone(), c.clone());
            p.actor.w[idx] += H;
            m.actor.w[idx] -= H;
            assert_close(
                (objective(&p) - objective(&m)) / (2.0 * H),
                gw[idx],
                "preview ∂J/∂W_a",
            );
        }
        for idx in 0..gv.len() {
            let (mut p, mut m) = (c.clone(), c.clone());
            p.actor.v[idx] += H;
            m.actor.v[idx] -= H;
            assert_close(
                (objective(&p) - objective(&m)) / (2.0 * H),
                gv[idx],
                "preview ∂J/∂V_a",
            );
        }
    }
}

/// The preview's sensitivity `D = ∂x̂(t+T)/∂v` to the held input, against
/// central differences of the rolled-out state.
#[test]
fn preview_sensitivity_matches_finite_difference() {
    let mut c = scaled_controller(3, 2);
    set_state(&mut c, &[0.2, -0.5, 0.9]);
    c.forward(0.1);
    let d = c.ws.prev_d.clone();
    let g = c.config.gamma_c;
    for i in 0..2 {
        let roll = |delta: f64| {
            let mut c = c.clone();
            // v = γ̄_c û: move û by δ/γ̄_c to move v by δ.
            c.ws.u[i] += delta / g;
            let p = c.config.preview.unwrap();
            c.preview(0.1, p);
            c.ws.prev_y.clone()
        };
        let (yp, ym) = (roll(H), roll(-H));
        for j in 0..3 {
            assert_close((yp[j] - ym[j]) / (2.0 * H), d[(j, i)], "∂x̂(t+T)/∂v");
        }
    }
}

/// `ĝ = ∂x̂⁺/∂u / Δt` with the identifier's inputs scaled.
#[test]
fn identifier_input_gradient_with_scales_matches_finite_difference() {
    let mut c = scaled_controller(3, 2);
    set_state(&mut c, &[0.2, -0.5, 0.9]);
    c.forward(0.1);
    let g_hat = c.ws.g_hat.clone();
    let u = c.ws.u.clone();
    for i in 0..2 {
        let next = |delta: f64| {
            let mut c = c.clone();
            c.ws.roll_x.copy_from(&c.ws.x_s);
            c.ws.roll_u.copy_from(&u);
            c.ws.roll_u[i] += delta;
            c.identifier_branches();
            c.ws.x_hat_u.clone()
        };
        let (p, m) = (next(H), next(-H));
        for j in 0..3 {
            let fd = (p[j] - m[j]) / (2.0 * H) / c.config.dt_s;
            assert_close(fd, g_hat[(j, i)], "scaled ĝ");
        }
    }
}

/// At the bound, a gradient pointing back inside passes with the release on
/// and is stopped without it; one pointing further out is stopped either way.
#[test]
fn saturation_release_lets_only_inward_gradients_through() {
    let mut c = scaled_controller(2, 1);
    c.config.u_max = Some(UMax::One(1e-6));
    set_state(&mut c, &[0.9, -0.7]);
    c.forward(0.0);
    c.actor_gradient();
    let out = c.ws.actor_pass.output[0];
    let dj = c.ws.dj_du[0];
    assert!(out.abs() > 1e-6);
    // Whatever passed points inward (descent moves û by −∂J/∂û).
    assert!(dj == 0.0 || dj * out > 0.0, "dj {dj}, out {out}");
    let mut off = c.clone();
    off.config.saturation_release = false;
    off.actor_gradient();
    assert_eq!(off.ws.dj_du[0], 0.0);
}

/// The normalised step with the look-ahead still descends its objective.
#[test]
fn normalized_preview_step_descends_its_objective() {
    let mut c = scaled_controller(2, 1);
    c.config.actor_normalized = true;
    set_state(&mut c, &[1.0, -0.4]);
    c.forward(0.0);
    let before = c.actor_objective;
    c.actor_gradient();
    c.normalize_actor_step();
    let eta = 1e-3;
    axpy(&mut c.actor.w, -eta, &c.ws.grad_actor_w, 1.0);
    axpy(&mut c.actor.v, -eta, &c.ws.grad_actor_v, 1.0);
    c.forward(0.0);
    assert!(
        c.actor_objective < before,
        "{} ≥ {before}",
        c.actor_objective
    );
}

/// The identifier's loss gradient with its inputs scaled (`[x − o; u]` divided
/// per entry), against central differences, as for the unscaled identifier.
#[test]
fn identifier_gradient_with_scales_matches_finite_difference() {
    let mut c = scaled_controller(2, 2);
    let t = 0.2;
    set_state(&mut c, &[0.3, -0.6]);
    c.forward(t);
    let x_next = [0.35, -0.52];
    let loss = |c: &Controller| {
        let mut c = c.clone();
        c.forward(t);
        let g = c.config.gamma_c;
        (0..2)
            .map(|j| {
                let x_hat = g * c.ws.x_hat_u[j] + (1.0 - g) * c.ws.x_hat_0[j];
                let x_tilde = x_next[j] - x_hat;
                0.5 * x_tilde * x_tilde * (-1.0 / (c.config.a_c[j] * c.config.dt_s))
            })
            .sum::<f64>()
    };
    let g = c.config.gamma_c;
    for j in 0..2 {
        c.ws.x_tilde[j] = x_next[j] - (g * c.ws.x_hat_u[j] + (1.0 - g) * c.ws.x_hat_0[j]);
    }
    c.identifier_gradient();
    let (gw, gv) = (c.ws.grad_id_w.clone(), c.ws.grad_id_v.clone());
    for idx in 0..gw.len() {
        let (mut p, mut m) = (c.clone(), c.clone());
        p.identifier.w[idx] += H;
        m.identifier.w[idx] -= H;
        assert_close((loss(&p) - loss(&m)) / (2.0 * H), gw[idx], "scaled ∂L/∂W_i");
    }
    for idx in 0..gv.len() {
        let (mut p, mut m) = (c.clone(), c.clone());
        p.identifier.v[idx] += H;
        m.identifier.v[idx] -= H;
        assert_close((loss(&p) - loss(&m)) / (2.0 * H), gv[idx], "scaled ∂L/∂V_i");
    }
}

/// The Riccati critic: with the identifier held, the recursion converges to
/// the LQR value of its linearisation, `P` with
/// `AᵀP + PA − γ̄_c² P B R⁻¹ Bᵀ P + Q = 0` (to the order of its step), `A` and
/// `B` taken here from central differences of the identifier's model
/// `A_c(x − o) + F̂(x, u)`; the critic's weights are `P`'s quadratic form.
#[test]
fn riccati_critic_converges_to_the_identified_lqr_value() {
    for (n_x, n_u) in [(2, 1), (2, 2), (3, 2)] {
        let mut c = scaled_controller(n_x, n_u);
        // A step of h = 2·10⁻⁴ s of pseudo-time per call.
        let rate = 2e-4 / c.config.dt_s;
        c.config.preview.as_mut().unwrap().riccati_rate = rate;
        let x: Vec<f64> = (0..n_x).map(|j| 0.3 - 0.2 * j as f64).collect();
        set_state(&mut c, &x);
        c.forward(0.2);
        for _ in 0..200_000 {
            c.riccati_step(rate);
        }
        let drift = |c: &Controller, x: &[f64], u: &[f64]| -> Vec<f64> {
            let mut c = c.clone();
            c.ws.roll_x.as_mut_slice().copy_from_slice(x);
            c.ws.roll_u.as_mut_slice().copy_from_slice(u);
            c.identifier_branches();
            (0..n_x)
                .map(|j| (c.ws.x_hat_u[j] - x[j]) / c.config.dt_s)
                .collect()
        };
        let u = c.ws.u.as_slice().to_vec();
        let mut a = DMatrix::zeros(n_x, n_x);
        for k in 0..n_x {
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[k] += H;
            xm[k] -= H;
            let (fp, fm) = (drift(&c, &xp, &u), drift(&c, &xm, &u));
            for j in 0..n_x {
                a[(j, k)] = (fp[j] - fm[j]) / (2.0 * H);
            }
        }
        let mut b = DMatrix::zeros(n_x, n_u);
        for i in 0..n_u {
            let (mut up, mut um) = (u.clone(), u.clone());
            up[i] += H;
            um[i] -= H;
            let (fp, fm) = (drift(&c, &x, &up), drift(&c, &x, &um));
            for j in 0..n_x {
                b[(j, i)] = (fp[j] - fm[j]) / (2.0 * H);
            }
        }
        let p = c.ws.ric_p.clone();
        let g = c.config.gamma_c;
        let r_inv = DMatrix::from_diagonal(&DVector::from_iterator(
            n_u,
            c.config.r.iter().map(|r| 1.0 / r),
        ));
        let q = DMatrix::from_diagonal(&DVector::from_column_slice(&c.config.q));
        let residual =
            a.transpose() * &p + &p * &a - &p * &b * r_inv * b.transpose() * &p * (g * g) + &q;
        assert!(
            residual.norm() < 1e-2 * q.norm(),
            "({n_x}, {n_u}): ARE residual {} with P = {p}",
            residual.norm()
        );
        assert!(
            p.symmetric_eigenvalues().min() > 0.0,
            "P is positive definite"
        );
        let e = DVector::from_iterator(n_x, (0..n_x).map(|j| 0.7 - 0.4 * j as f64));
        assert_close(c.critic.value(&e), (e.transpose() * &p * &e)[0], "V̂ = eᵀPe");
    }
}

/// Under delay the command weight is `R (1 + (T/τ)²)`, `T` the assumed
/// actuator delay plus the mean age of the samples used; without delay, with
/// compensation off or with `τ = 0` it is `R` to the bit.
#[test]
fn the_command_weight_grows_with_the_loops_dead_time() {
    let reference = ReferenceSpec::new(vec![SignalSpec::sin(1.0, 1.0, 0.3); 2]);
    let build = |actuator_delay_steps: u32, compensation: bool, tau: f64| {
        let mut config = config(2, 1);
        config.actuator_delay_steps = actuator_delay_steps;
        config.delay_compensation = compensation;
        config.delay_detune_s = tau;
        Controller::new(
            config,
            reference.clone(),
            &mut stream(5, Stream::ControllerWeights),
        )
        .unwrap()
    };
    let r = config(2, 1).r;
    let tau = 0.02;
    let mut c = build(3, true, tau);
    let dt = c.config.dt_s;
    // No sample yet: the dead time is the actuator's delay.
    c.step(0.0, None);
    let expected = |t_s: f64| r[0] * (1.0 + (t_s / tau).powi(2));
    assert_eq!(c.command_weight()[0], expected(3.0 * dt));
    // Samples 4 and 6 steps old (measured at steps 2 and 4): a mean age of 5.
    for k in 1..=10u64 {
        let x = [0.1, 0.2];
        let age_steps = match k {
            6 => 4,
            10 => 6,
            _ => {
                c.step(k as f64 * dt, None);
                continue;
            }
        };
        c.step_sample(k as f64 * dt, Some(Sample { x: &x, age_steps }));
        assert!(!c.telemetry().estimated, "step {k}");
    }
    let want = expected((3.0 + 5.0) * dt);
    assert!(
        (c.command_weight()[0] - want).abs() <= 1e-12 * want,
        "{:?}",
        c.command_weight()
    );
    assert!(c.command_weight()[0] > 10.0 * r[0]);

    for mut unchanged in [
        build(0, true, tau),
        build(3, false, tau),
        build(3, true, 0.0),
    ] {
        for k in 0..20 {
            let x = [0.1 * k as f64, -0.2];
            let sample = (k % 3 != 1).then_some(&x[..]);
            unchanged.step(k as f64 * dt, sample);
        }
        assert_eq!(unchanged.command_weight(), &r[..]);
    }
}

/// With integral action (`z ≠ 0`, the reference shifted by `−k z`) and the
/// preview's horizon stretched by the loop's dead time, the actor's gradient
/// still matches central differences of the objective in force.
#[test]
fn actor_gradient_with_integral_action_and_dead_time_matches_finite_difference() {
    for (n_x, n_u) in [(2, 1), (3, 2)] {
        let mut c = scaled_controller(n_x, n_u);
        c.config.preview.as_mut().unwrap().riccati_rate = 0.5;
        c.config.preview.as_mut().unwrap().per_dead_time = 1.7;
        c.dead_time_s = 0.4;
        assert_eq!(c.preview_in_force().unwrap().horizon_s, 1.7 * 0.4);
        c.config.integral_rate = (0..n_x).map(|j| 0.5 + j as f64).collect();
        for j in 0..n_x {
            c.ws.integral[j] = 0.3 - 0.2 * j as f64;
        }
        let x: Vec<f64> = (0..n_x).map(|j| 0.4 - 0.3 * j as f64).collect();
        let t = 0.37;
        set_state(&mut c, &x);
        c.forward(t);
        let shifted = c.reference.value(t)[0] - 0.5 * 0.3;
        assert!((c.ws.x_d[0] - shifted).abs() < 1e-12, "x_d − k z");
        c.actor_gradient();
        let (gw, gv) = (c.ws.grad_actor_w.clone(), c.ws.grad_actor_v.clone());
        let objective = |c: &Controller| {
            let mut c = c.clone();
            c.forward(t);
            c.actor_objective
        };
        for (idx, an) in gw.iter().enumerate() {
            let (mut p, mut m) = (c.clone(), c.clone());
            p.actor.w[idx] += H;
            m.actor.w[idx] -= H;
            let fd = (objective(&p) - objective(&m)) / (2.0 * H);
            assert_close(fd, *an, "integral ∂J/∂W_a");
        }
        for (idx, an) in gv.iter().enumerate() {
            let (mut p, mut m) = (c.clone(), c.clone());
            p.actor.v[idx] += H;
            m.actor.v[idx] -= H;
            let fd = (objective(&p) - objective(&m)) / (2.0 * H);
            assert_close(fd, *an, "integral ∂J/∂V_a");
        }
    }
}

/// `z` integrates the error from the reference itself (not the shifted
/// one), by `Δt ê` a step, only for the states with a rate, and holds while
/// the command is at its bound.
#[test]
fn the_integral_integrates_the_true_error_and_holds_at_the_bound() {
    let mut config = config(2, 1);
    config.integral_rate = vec![2.0, 0.0];
    config.dt_s = 0.01;
    let reference = ReferenceSpec::new(vec![SignalSpec::constant(0.5), SignalSpec::constant(0.0)]);
    let mut c =
        Controller::new(config, reference, &mut stream(3, Stream::ControllerWeights)).unwrap();
    let x = [0.8, 0.1];
    let mut z = 0.0;
    for k in 0..5 {
        c.step(k as f64 * 0.01, Some(&x));
        z += 0.01 * (0.8 - 0.5);
        assert!(
            (c.ws.integral[0] - z).abs() < 1e-12,
            "step {k}: {}",
            c.ws.integral[0]
        );
        assert_eq!(c.ws.integral[1], 0.0);
        // The error the controller acted on is against x_d − k z (z before the step).
        let before = z - 0.01 * 0.3;
        assert!((c.telemetry().e[0] - (0.3 + 2.0 * before)).abs() < 1e-12);
    }
    c.config.u_max = Some(UMax::One(1e-9));
    c.step(0.05, Some(&x));
    assert!((c.ws.integral[0] - z).abs() < 1e-12, "held at the bound");
}

#[test]
fn integral_and_dead_time_settings_are_checked() {
    let mut cfg = config(2, 1);
    cfg.integral_rate = vec![1.0];
    assert_eq!(cfg.validate().unwrap_err().field, "integral_rate");
    cfg.integral_rate = vec![1.0, -0.1];
    assert_eq!(cfg.validate().unwrap_err().field, "integral_rate");
    cfg.integral_rate = vec![1.0, 0.0];
    cfg.preview = Some(Preview {
        horizon_s: 0.1,
        steps: 2,
        riccati_rate: 1.0,
        per_dead_time: -1.0,
        plant_cycles: 0.0,
    });
    assert_eq!(cfg.validate().unwrap_err().field, "preview.per_dead_time");
    cfg.preview.as_mut().unwrap().per_dead_time = 1.7;
    assert!(cfg.validate().is_ok());
    // An old configuration without the fields still parses, with both off.
    let mut json = serde_json::to_value(config(2, 1)).unwrap();
    json.as_object_mut().unwrap().remove("integral_rate");
    let back: AicConfig = serde_json::from_value(json).unwrap();
    assert!(back.integral_rate.is_empty());
}

/// The horizon in force follows the dead time the controller measured: the
/// assumed actuator delay plus the mean age of the samples used.
#[test]
fn the_preview_horizon_follows_the_loops_dead_time() {
    let mut config = config(2, 1);
    config.actuator_delay_steps = 3;
    config.preview = Some(Preview {
        horizon_s: 0.1,
        steps: 2,
        riccati_rate: 1.0,
        per_dead_time: 2.0,
        plant_cycles: 0.0,
    });
    let reference = ReferenceSpec::new(vec![SignalSpec::sin(1.0, 1.0, 0.3); 2]);
    let mut c =
        Controller::new(config, reference, &mut stream(5, Stream::ControllerWeights)).unwrap();
    let dt = c.config.dt_s;
    c.step(0.0, None);
    assert_eq!(c.preview_in_force().unwrap().horizon_s, 2.0 * 3.0 * dt);
    for k in 1..=6u64 {
        let x = [0.1, 0.2];
        if k == 6 {
            c.step_sample(
                k as f64 * dt,
                Some(Sample {
                    x: &x,
                    age_steps: 5,
                }),
            );
        } else {
            c.step(k as f64 * dt, None);
        }
    }
    let want = 2.0 * (3.0 + 5.0) * dt;
    assert!((c.preview_in_force().unwrap().horizon_s - want).abs() < 1e-12);
}
