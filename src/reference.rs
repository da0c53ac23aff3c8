//! Reference trajectories `x_d(t)` as serialisable specs: per state, a constant
//! plus a sum of sinusoids. The spec travels inside a run spec so that the
//! controller computes `x_d(t)` on its own side, as a real loop would.

use serde::{Deserialize, Serialize};

/// `amplitude · sin(omega_rad_s · t + phase_rad)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Sinusoid {
    pub amplitude: f64,
    pub omega_rad_s: f64,
    #[serde(default)]
    pub phase_rad: f64,
}

/// One state's reference: `constant + Σ sinusoids`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, schemars::JsonSchema)]
pub struct SignalSpec {
    #[serde(default)]
    pub constant: f64,
    #[serde(default)]
    pub sinusoids: Vec<Sinusoid>,
}

impl SignalSpec {
    pub fn constant(value: f64) -> Self {
        Self {
            constant: value,
            sinusoids: Vec::new(),
        }
    }
    pub fn sin(amplitude: f64, omega_rad_s: f64, phase_rad: f64) -> Self {
        Self {
            constant: 0.0,
            sinusoids: vec![Sinusoid {
                amplitude,
                omega_rad_s,
                phase_rad,
            }],
        }
    }
    pub fn plus_sin(mut self, amplitude: f64, omega_rad_s: f64, phase_rad: f64) -> Self {
        self.sinusoids.push(Sinusoid {
            amplitude,
            omega_rad_s,
            phase_rad,
        });
        self
    }

    pub fn value(&self, t_s: f64) -> f64 {
        self.constant
            + self
                .sinusoids
                .iter()
                .map(|s| s.amplitude * (s.omega_rad_s * t_s + s.phase_rad).sin())
                .sum::<f64>()
    }

    pub fn rate(&self, t_s: f64) -> f64 {
        self.sinusoids
            .iter()
            .map(|s| s.amplitude * s.omega_rad_s * (s.omega_rad_s * t_s + s.phase_rad).cos())
            .sum()
    }

    fn is_finite(&self) -> bool {
        self.constant.is_finite()
            && self.sinusoids.iter().all(|s| {
                s.amplitude.is_finite() && s.omega_rad_s.is_finite() && s.phase_rad.is_finite()
            })
    }
}

/// The reference of every state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, schemars::JsonSchema)]
#[serde(transparent)]
pub struct ReferenceSpec {
    pub states: Vec<SignalSpec>,
}

impl ReferenceSpec {
    pub fn new(states: Vec<SignalSpec>) -> Self {
        Self { states }
    }
    pub fn n_x(&self) -> usize {
        self.states.len()
    }
    pub fn value_into(&self, t_s: f64, out: &mut [f64]) {
        for (o, s) in out.iter_mut().zip(&self.states) {
            *o = s.value(t_s);
        }
    }
    pub fn rate_into(&self, t_s: f64, out: &mut [f64]) {
        for (o, s) in out.iter_mut().zip(&self.states) {
            *o = s.rate(t_s);
        }
    }
    pub fn value(&self, t_s: f64) -> Vec<f64> {
        let mut out = vec![0.0; self.n_x()];
        self.value_into(t_s, &mut out);
        out
    }
    pub fn is_finite(&self) -> bool {
        self.states.iter().all(SignalSpec::is_finite)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn value_and_rate_of_the_simo_reference() {
        let r = ReferenceSpec::new(vec![
            SignalSpec::sin(1.0, 1.0, 0.0),
            SignalSpec::sin(1.0, 1.0, 0.0).plus_sin(1.0, 1.0, std::f64::consts::FRAC_PI_2),
        ]);
        let t = 0.7_f64;
        let v = r.value(t);
        assert!((v[0] - t.sin()).abs() < 1e-15);
        assert!((v[1] - (t.sin() + t.cos())).abs() < 1e-15);
        let mut rate = [0.0; 2];
        r.rate_into(t, &mut rate);
        assert!((rate[0] - t.cos()).abs() < 1e-15);
        assert!((rate[1] - (t.cos() - t.sin())).abs() < 1e-15);
    }

    #[test]
    fn serialises_as_a_list_of_states() {
        let r = ReferenceSpec::new(vec![SignalSpec::constant(50.0)]);
        let json = serde_json::to_string(&r).unwrap();
        assert_eq!(json, r#"[{"constant":50.0,"sinusoids":[]}]"#);
        let back: ReferenceSpec = serde_json::from_str(r#"[{"constant":50}]"#).unwrap();
        assert_eq!(back, r);
    }
}
