//! The identifier's command scale from the commands the controller issues
//! ([`super::AicConfig::command_scale_tracking_s`]): each input's scale
//! follows [`COMMAND_SCALE_PER_RMS`] times the RMS of its command (an
//! exponential average of `û²`), and the identifier's weights on that input
//! are rescaled with it, `V̂_i[:, u_i] ← V̂_i[:, u_i] · s'/s`, so that
//! `V̂_i [x; u/s]` — the model — is the same before and after.
//!
//! Why: the sigmoids of the identifier learn `ĝ` well only while they see
//! commands of order one. No fixed scale does that for every plant: the
//! command a plant needs is `g⁻¹(ẋ_d − f)`, which neither the reference's
//! rate nor the actuator's bound tells (a stiff pendulum driven gently needs
//! `ω_n² a / b`, far above `a ω_ref`; a bound may be ten times what any
//! reference needs). The commands the controller ends up issuing do.

use super::{AicConfig, Controller};

/// A command scale is this many times its command's RMS: a sinusoidal
/// command then peaks near 2/3 of its scale, where the bipolar sigmoid is
/// still close to linear.
pub const COMMAND_SCALE_PER_RMS: f64 = 1.5;

/// A scale never falls below this fraction of its starting value (a
/// command that is zero for a while must not blow its noise up).
const FLOOR_FRACTION: f64 = 0.01;

/// The running mean square of each command and the scales' bounds.
#[derive(Debug, Clone)]
pub(super) struct CommandScale {
    mean_square: Vec<f64>,
    floor: Vec<f64>,
    /// The actuator's bound, where there is one: a larger scale would
    /// squeeze every command the plant can get.
    ceiling: Vec<f64>,
}

impl CommandScale {
    /// `None` when the config keeps its scales fixed.
    pub(super) fn new(config: &AicConfig) -> Option<Self> {
        if config.command_scale_tracking_s <= 0.0 {
            return None;
        }
        let start: Vec<f64> = (0..config.n_u)
            .map(|i| {
                config
                    .identifier_input_scale
                    .get(config.n_x + i)
                    .copied()
                    .unwrap_or(1.0)
            })
            .collect();
        Some(Self {
            mean_square: start
                .iter()
                .map(|s| (s / COMMAND_SCALE_PER_RMS).powi(2))
                .collect(),
            floor: start.iter().map(|s| FLOOR_FRACTION * s).collect(),
            ceiling: (0..config.n_u)
                .map(|i| config.u_max.as_ref().map_or(f64::INFINITY, |u| u.of(i)))
                .collect(),
        })
    }

    /// The scale input `i` should have now.
    fn target(&self, i: usize) -> f64 {
        (COMMAND_SCALE_PER_RMS * self.mean_square[i].sqrt())
            .clamp(self.floor[i], self.ceiling[i].max(self.floor[i]))
    }
}

impl Controller {
    /// Folds this step's command into the mean squares and moves every
    /// command scale there, the identifier's weights with it.
    pub(super) fn track_command_scale(&mut self) {
        let Some(scale) = self.command_scale.as_mut() else {
            return;
        };
        let c = &mut self.config;
        let rate = (c.dt_s / c.command_scale_tracking_s).min(1.0);
        if c.identifier_input_scale.is_empty() {
            c.identifier_input_scale = vec![1.0; c.n_x + c.n_u];
        }
        for i in 0..c.n_u {
            let u = self.ws.u[i];
            scale.mean_square[i] += rate * (u * u - scale.mean_square[i]);
            let column = c.n_x + i;
            let (old, new) = (c.identifier_input_scale[column], scale.target(i));
            if new != old {
                self.identifier.v.column_mut(column).scale_mut(new / old);
                c.identifier_input_scale[column] = new;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aic::{default_controller, defaults::reference_scale, UMax};
    use crate::reference::{ReferenceSpec, SignalSpec};
    use crate::rng::{stream, Stream};

    fn controller(tracking_s: f64) -> Controller {
        let reference = ReferenceSpec::new(vec![
            SignalSpec::sin(1.0, 2.0, 0.0),
            SignalSpec::sin(2.0, 2.0, 1.5),
        ]);
        let mut config = default_controller(&crate::aic::defaults::ControllerInputs {
            n_x: 2,
            n_u: 1,
            dt_s: 0.01,
            q: vec![1.0, 0.2],
            r: vec![1e-3],
            u_max: Some(UMax::One(50.0)),
            scales: reference_scale(&reference),
        });
        config.command_scale_tracking_s = tracking_s;
        Controller::new(config, reference, &mut stream(3, Stream::ControllerWeights)).unwrap()
    }

    /// The scale moves toward 1.5 × RMS of the commands, and the identifier's
    /// output for the same state and command does not change when it does.
    #[test]
    fn the_scale_follows_the_commands_and_the_model_stays_the_same() {
        let mut c = controller(0.05);
        let start = c.config.identifier_input_scale[2];
        let probe = [0.3, -0.2, 7.0];
        let model = |c: &Controller| {
            let s = &c.config.identifier_input_scale;
            let input: Vec<f64> = probe
                .iter()
                .zip(s)
                .map(|(v, s)| v / s)
                .chain([1.0])
                .collect();
            let mut pass = crate::aic::MlpPass::new(c.identifier.n_hidden(), 2);
            c.identifier
                .forward(&nalgebra::DVector::from_vec(input), &mut pass);
            pass.output.clone()
        };
        let before = model(&c);
        // A command of RMS 8 held for many time constants.
        for k in 0..2000 {
            c.ws.u[0] = if k % 2 == 0 { 8.0 } else { -8.0 };
            c.track_command_scale();
        }
        let now = c.config.identifier_input_scale[2];
        assert!(
            (now - 12.0).abs() < 1e-6,
            "scale {now} (started at {start})"
        );
        let after = model(&c);
        assert!((&before - &after).norm() < 1e-9 * (1.0 + before.norm()));
    }

    #[test]
    fn the_scale_stays_between_its_floor_and_the_bound() {
        let mut c = controller(0.05);
        let start = c.config.identifier_input_scale[2];
        c.ws.u[0] = 0.0;
        for _ in 0..5000 {
            c.track_command_scale();
        }
        assert!((c.config.identifier_input_scale[2] - FLOOR_FRACTION * start).abs() < 1e-12);
        c.ws.u[0] = 1e6;
        for _ in 0..5000 {
            c.track_command_scale();
        }
        assert_eq!(c.config.identifier_input_scale[2], 50.0);
        // Off: the scale never moves.
        let mut fixed = controller(0.0);
        fixed.ws.u[0] = 100.0;
        fixed.track_command_scale();
        assert_eq!(fixed.config.identifier_input_scale[2], start);
    }
}
