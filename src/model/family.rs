//! The plant family the default controller is judged on: a seeded generator
//! of [`crate::plants::family`]'s plants, each with the description a plant
//! would advertise ([`ModelDescription`]: reference, cost, bound, horizon).
//!
//! A member is drawn from its seed alone ([`member`]). Two disjoint seed
//! ranges ([`FamilyRange`]): *development* (seeds from 0), which a rule may be
//! tuned on, and *test* (seeds from [`TEST_FIRST_SEED`]), which is only ever
//! reported. The ranges (`log-uniform` unless said):
//!
//! | what | range |
//! |---|---|
//! | kind | pendulum, Duffing, Van der Pol, mass chain, two tanks (one in five each) |
//! | natural frequency `ω_n` | 0.3–10 rad/s (a tank: its linearised rate) |
//! | damping ratio `ζ` | 0.02–1 (Van der Pol: 0.02–0.5 of negative damping) |
//! | input gain `b` | 0.2–5; half the pendulums, Duffings and Van der Pols `b (1 + κ cos x₁)`, κ uniform 0.2–0.6 |
//! | open loop | pendulums inverted one time in three (pole `+ω_n`), Van der Pol always unstable |
//! | reference frequency | 0.1–3 × `ω_n` |
//! | amplitude | inside the plant's range: pendulum 0.1–0.8 rad (inverted 0.05–0.4), Duffing 0.3–1.5 with the cubic force 0.2–1× the linear at the peak, Van der Pol 0.3–2, chain 0.2–2, tanks 10–40 % of a level of 5–20 |
//!
//! Every reference is one the plant can follow exactly (`ẋ_d` equals `f(x_d)`
//! in the states no input drives), centred on the origin or offset by up to
//! half its swing. The description's cost weighs each state's error by its
//! reference's swing (`q_j = w_j / s_j²`, `w` 1 for positions and levels, 0.2
//! for the rest) and each command by the largest the reference needs, `u_pk`
//! (`r = 10⁻³ / u_pk²`); the bound is `3 u_pk`. A run lasts four periods of
//! its slowest reference, 20–120 s, at 1 ms (2 ms when nothing is faster
//! than 2 rad/s), and starts 30 % of the first state's swing off the reference.

use std::collections::BTreeMap;
use std::f64::consts::{FRAC_PI_2, PI};
use std::sync::Arc;

use rand::RngCore;
use serde::{Deserialize, Serialize};

use super::{ModelDescription, PlantEntry};
use crate::aic::UMax;
use crate::plants::family::{ChainLayout, Duffing, MassChain, Pendulum, TwoTank, VanDerPol};
use crate::plants::Plant;
use crate::reference::{ReferenceSpec, SignalSpec};
use crate::rng::{stream, uniform, Stream, StreamRng};

/// The first seed of the test range; development seeds are `0 ..` below it.
pub const TEST_FIRST_SEED: u64 = 1_000_000;

/// Which seeds a member comes from.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum FamilyRange {
    /// Seeds `0 .. 10⁶`: tune on these.
    Development,
    /// Seeds from 10⁶: report these, never tune on them.
    Test,
}

impl FamilyRange {
    /// The seed of the range's `index`-th member.
    pub fn seed(self, index: usize) -> u64 {
        match self {
            FamilyRange::Development => index as u64,
            FamilyRange::Test => TEST_FIRST_SEED + index as u64,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            FamilyRange::Development => "development",
            FamilyRange::Test => "test",
        }
    }
}

/// What a member is, in the generator's terms (for people and `--json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct FamilyParams {
    /// `pendulum`, `inverted_pendulum`, `duffing`, `vanderpol`, `chain`,
    /// `lagged_chain`, `coupled_chain` or `two_tank`.
    pub kind: String,
    pub n_x: usize,
    pub n_u: usize,
    pub omega_n_rad_s: f64,
    /// Damping ratio (Van der Pol: of its negative damping; a tank: none).
    pub zeta: f64,
    pub input_gain: f64,
    /// `κ` of a state-dependent gain `b (1 + κ cos x₁)`; 0: constant.
    pub gain_swing: f64,
    pub open_loop_unstable: bool,
    /// The reference's (fastest) frequency over `ω_n`.
    pub reference_ratio: f64,
    pub reference_omega_rad_s: f64,
    /// The first state's reference swing.
    pub amplitude: f64,
    /// What only some kinds have (`k3`, `tau_s`, `coupling`, `level`, …).
    pub extra: BTreeMap<String, f64>,
}

/// One member: its description and plant, and what it was drawn as.
#[derive(Debug, Clone)]
pub struct FamilyMember {
    pub seed: u64,
    pub params: FamilyParams,
    pub entry: PlantEntry,
}

/// Draws from the member's own stream.
struct Draw(StreamRng);

impl Draw {
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * uniform(self.0.next_u64())
    }
    fn log_uniform(&mut self, lo: f64, hi: f64) -> f64 {
        (self.uniform(lo.ln(), hi.ln())).exp()
    }
    fn chance(&mut self, p: f64) -> bool {
        uniform(self.0.next_u64()) < p
    }
    fn pick(&mut self, n: usize) -> usize {
        ((uniform(self.0.next_u64()) * n as f64) as usize).min(n - 1)
    }
}

/// The shared draws of a member: `ω_n`, `ζ`, `b`, `κ`, the reference ratio.
struct Common {
    omega_n: f64,
    zeta: f64,
    b: f64,
    kappa: f64,
    ratio: f64,
}

impl Common {
    fn draw(d: &mut Draw, zeta_max: f64, gain_may_swing: bool) -> Self {
        let omega_n = d.log_uniform(0.3, 10.0);
        let zeta = d.log_uniform(0.02, zeta_max);
        let b = d.log_uniform(0.2, 5.0);
        let kappa = if gain_may_swing && d.chance(0.5) {
            d.uniform(0.2, 0.6)
        } else {
            0.0
        };
        let ratio = d.log_uniform(0.1, 3.0);
        Self {
            omega_n,
            zeta,
            b,
            kappa,
            ratio,
        }
    }
    fn omega_ref(&self) -> f64 {
        self.ratio * self.omega_n
    }
}

/// A position `c + a sin(ωt + φ)` and its velocity.
fn position_and_velocity(c: f64, a: f64, omega: f64, phase: f64) -> (SignalSpec, SignalSpec) {
    (
        SignalSpec::constant(c).plus_sin(a, omega, phase),
        SignalSpec::sin(a * omega, omega, phase + FRAC_PI_2),
    )
}

/// An offset of up to half the swing, one time in two.
fn offset(d: &mut Draw, a: f64) -> f64 {
    if d.chance(0.5) {
        d.uniform(-0.5, 0.5) * a
    } else {
        0.0
    }
}

/// What a kind's draw gives back before the description is built.
struct Drawn {
    plant: Arc<dyn Plant>,
    params: FamilyParams,
    reference: Vec<SignalSpec>,
    /// `w_j` of each state's cost.
    weights: Vec<f64>,
    /// The fastest rate of the plant's own, rad/s.
    plant_rate: f64,
}

fn params(
    kind: &str,
    c: &Common,
    n: (usize, usize),
    unstable: bool,
    amplitude: f64,
) -> FamilyParams {
    FamilyParams {
        kind: kind.into(),
        n_x: n.0,
        n_u: n.1,
        omega_n_rad_s: c.omega_n,
        zeta: c.zeta,
        input_gain: c.b,
        gain_swing: c.kappa,
        open_loop_unstable: unstable,
        reference_ratio: c.ratio,
        reference_omega_rad_s: c.omega_ref(),
        amplitude,
        extra: BTreeMap::new(),
    }
}

fn pendulum(d: &mut Draw) -> Drawn {
    let c = Common::draw(d, 1.0, true);
    let inverted = d.chance(1.0 / 3.0);
    let a = if inverted {
        d.uniform(0.05, 0.4)
    } else {
        d.uniform(0.1, 0.8)
    };
    let (p, v) = position_and_velocity(offset(d, a), a, c.omega_ref(), 0.0);
    let kind = if inverted {
        "inverted_pendulum"
    } else {
        "pendulum"
    };
    Drawn {
        plant: Arc::new(Pendulum {
            omega_n: c.omega_n,
            zeta: c.zeta,
            b: c.b,
            kappa: c.kappa,
            inverted,
        }),
        params: params(kind, &c, (2, 1), inverted, a),
        reference: vec![p, v],
        weights: vec![1.0, 0.2],
        plant_rate: c.omega_n,
    }
}

fn duffing(d: &mut Draw) -> Drawn {
    let c = Common::draw(d, 1.0, true);
    let a = d.uniform(0.3, 1.5);
    let hardening = d.uniform(0.2, 1.0);
    let k3 = hardening * c.omega_n.powi(2) / (a * a);
    let (p, v) = position_and_velocity(offset(d, a), a, c.omega_ref(), 0.0);
    let mut params = params("duffing", &c, (2, 1), false, a);
    params.extra.insert("k3".into(), k3);
    Drawn {
        plant: Arc::new(Duffing {
            omega_n: c.omega_n,
            zeta: c.zeta,
            k3,
            b: c.b,
            kappa: c.kappa,
        }),
        params,
        reference: vec![p, v],
        weights: vec![1.0, 0.2],
        plant_rate: c.omega_n * (1.0 + 3.0 * hardening).sqrt(),
    }
}

fn vanderpol(d: &mut Draw) -> Drawn {
    let c = Common::draw(d, 0.5, true);
    let a = d.uniform(0.3, 2.0);
    let (p, v) = position_and_velocity(0.0, a, c.omega_ref(), 0.0);
    Drawn {
        plant: Arc::new(VanDerPol {
            omega_n: c.omega_n,
            zeta: c.zeta,
            b: c.b,
            kappa: c.kappa,
        }),
        params: params("vanderpol", &c, (2, 1), true, a),
        reference: vec![p, v],
        weights: vec![1.0, 0.2],
        plant_rate: c.omega_n,
    }
}

fn chain(d: &mut Draw) -> Drawn {
    let c = Common::draw(d, 1.0, false);
    let a = d.uniform(0.2, 2.0);
    let w = c.omega_ref();
    match d.pick(3) {
        0 => {
            let (p, v) = position_and_velocity(offset(d, a), a, w, 0.0);
            Drawn {
                plant: Arc::new(MassChain {
                    omega_n: c.omega_n,
                    zeta: c.zeta,
                    b: c.b,
                    layout: ChainLayout::Single,
                }),
                params: params("chain", &c, (2, 1), false, a),
                reference: vec![p, v],
                weights: vec![1.0, 0.2],
                plant_rate: c.omega_n,
            }
        }
        1 => {
            let tau_s = d.uniform(0.1, 0.5) / c.omega_n;
            let (p, v) = position_and_velocity(0.0, a, w, 0.0);
            // F_d = p̈_d + ω_n² p_d + 2ζω_n ṗ_d: the force the reference needs.
            let force = SignalSpec::sin(a * (c.omega_n.powi(2) - w * w), w, 0.0).plus_sin(
                2.0 * c.zeta * c.omega_n * a * w,
                w,
                FRAC_PI_2,
            );
            let mut params = params("lagged_chain", &c, (3, 1), false, a);
            params.extra.insert("tau_s".into(), tau_s);
            Drawn {
                plant: Arc::new(MassChain {
                    omega_n: c.omega_n,
                    zeta: c.zeta,
                    b: c.b,
                    layout: ChainLayout::Lagged { tau_s },
                }),
                params,
                reference: vec![p, v, force],
                weights: vec![1.0, 0.2, 0.2],
                plant_rate: c.omega_n.max(1.0 / tau_s),
            }
        }
        _ => {
            let coupling = d.uniform(0.2, 1.0);
            let ratio_2 = d.log_uniform(0.1, 3.0);
            let a_2 = d.uniform(0.2, 2.0);
            let phase = d.uniform(0.0, 2.0 * PI);
            let (p1, v1) = position_and_velocity(0.0, a, w, 0.0);
            let (p2, v2) = position_and_velocity(0.0, a_2, ratio_2 * c.omega_n, phase);
            let mut params = params("coupled_chain", &c, (4, 2), false, a);
            params.extra.insert("coupling".into(), coupling);
            params.extra.insert("reference_ratio_2".into(), ratio_2);
            params.extra.insert("amplitude_2".into(), a_2);
            Drawn {
                plant: Arc::new(MassChain {
                    omega_n: c.omega_n,
                    zeta: c.zeta,
                    b: c.b,
                    layout: ChainLayout::Coupled { coupling },
                }),
                params,
                reference: vec![p1, p2, v1, v2],
                weights: vec![1.0, 1.0, 0.2, 0.2],
                plant_rate: c.omega_n * (1.0 + 2.0 * coupling).sqrt(),
            }
        }
    }
}

fn two_tank(d: &mut Draw) -> Drawn {
    let c = Common::draw(d, 1.0, false);
    let level = d.uniform(5.0, 20.0);
    // A tank at level h₀ relaxes at c / (2√h₀): make that ω_n.
    let outlet = 2.0 * c.omega_n * level.sqrt();
    let a = d.uniform(0.1, 0.4) * level;
    let level_2 = d.uniform(5.0, 20.0);
    let a_2 = d.uniform(0.1, 0.4) * level_2;
    let ratio_2 = d.log_uniform(0.1, 3.0);
    let phase = d.uniform(0.0, 2.0 * PI);
    let mut params = params("two_tank", &c, (2, 2), false, a);
    params.zeta = 0.0;
    params.extra.insert("level".into(), level);
    params.extra.insert("level_2".into(), level_2);
    params.extra.insert("reference_ratio_2".into(), ratio_2);
    Drawn {
        plant: Arc::new(TwoTank { outlet, b: c.b }),
        params,
        reference: vec![
            SignalSpec::constant(level).plus_sin(a, c.omega_ref(), 0.0),
            SignalSpec::constant(level_2).plus_sin(a_2, ratio_2 * c.omega_n, phase),
        ],
        weights: vec![1.0, 1.0],
        // Near its lowest level a tank is faster than at its centre.
        plant_rate: c.omega_n * (level / (level - a)).sqrt(),
    }
}

/// The largest command the reference needs, per input: `u = g⁻¹(ẋ_d − f(x_d))`
/// on each input's row, sampled over the longest period (the generator
/// knows `f` and `g`; the controller never does).
fn peak_inputs(plant: &dyn Plant, reference: &ReferenceSpec, period_s: f64) -> Vec<f64> {
    let (n_x, n_u) = (plant.n_x(), plant.n_u());
    let (mut f, mut g, mut rate) = (vec![0.0; n_x], vec![0.0; n_x * n_u], vec![0.0; n_x]);
    let mut peak = vec![0.0f64; n_u];
    for k in 0..=400 {
        let t = period_s * k as f64 / 400.0;
        let x_d = reference.value(t);
        plant.f(t, &x_d, &mut f);
        plant.g(t, &x_d, &mut g);
        reference.rate_into(t, &mut rate);
        for (i, peak) in peak.iter_mut().enumerate() {
            // Each input of a family plant acts on one row.
            if let Some(row) = (0..n_x).find(|&j| g[j * n_u + i] != 0.0) {
                let u = (rate[row] - f[row]) / g[row * n_u + i];
                *peak = peak.max(u.abs());
            }
        }
    }
    peak
}

/// The period of the reference's slowest sinusoid.
fn slowest_period_s(reference: &ReferenceSpec) -> f64 {
    let slowest = crate::aic::defaults::reference_scale(reference)
        .iter()
        .map(|s| s.omega_rad_s)
        .filter(|w| *w > 0.0)
        .fold(f64::INFINITY, f64::min);
    2.0 * PI / slowest
}

/// The `index`-th member of `range`.
pub fn member(range: FamilyRange, index: usize) -> FamilyMember {
    let seed = range.seed(index);
    let mut d = Draw(stream(seed, Stream::FamilyPlant));
    let drawn = match d.pick(5) {
        0 => pendulum(&mut d),
        1 => duffing(&mut d),
        2 => vanderpol(&mut d),
        3 => chain(&mut d),
        _ => two_tank(&mut d),
    };
    describe(seed, drawn)
}

/// The description of a drawn plant: cost, bound, step, horizon, start.
fn describe(seed: u64, drawn: Drawn) -> FamilyMember {
    let reference = ReferenceSpec::new(drawn.reference);
    let scales = crate::aic::defaults::reference_scale(&reference);
    let fastest = scales
        .iter()
        .map(|s| s.omega_rad_s)
        .fold(drawn.plant_rate, f64::max);
    let period_s = slowest_period_s(&reference);
    let u_peak: Vec<f64> = peak_inputs(drawn.plant.as_ref(), &reference, period_s)
        .into_iter()
        .map(|u| u.max(1e-3))
        .collect();
    let q = scales
        .iter()
        .zip(&drawn.weights)
        .map(|(s, w)| w / s.amplitude.max(1e-6).powi(2))
        .collect();
    let r = u_peak.iter().map(|u| 1e-3 / (u * u)).collect();
    let u_max = UMax::PerInput(u_peak.iter().map(|u| 3.0 * u).collect());
    let dt_s = if fastest > 2.0 { 0.001 } else { 0.002 };
    let duration_s = (4.0 * period_s).clamp(20.0, 120.0);
    let mut x0 = reference.value(0.0);
    x0[0] += 0.3 * scales[0].amplitude;
    let p = &drawn.params;
    let name = format!("{}-{seed}", p.kind);
    let description = format!(
        "{}: ω_n {:.2} rad/s, ζ {:.3}, b {:.2}{}, reference {:.2}× ω_n, amplitude {:.2}",
        p.kind,
        p.omega_n_rad_s,
        p.zeta,
        p.input_gain,
        if p.gain_swing > 0.0 {
            format!(" (1 + {:.2} cos x₁)", p.gain_swing)
        } else {
            String::new()
        },
        p.reference_ratio,
        p.amplitude
    );
    let model = ModelDescription {
        name,
        description,
        n_x: drawn.plant.n_x(),
        n_u: drawn.plant.n_u(),
        dt_s,
        duration_s,
        reference,
        q,
        r,
        x0: Some(x0),
        u_max: Some(u_max),
        state_bound: None,
        controller: None,
    };
    FamilyMember {
        seed,
        params: drawn.params,
        entry: PlantEntry {
            model,
            plant: drawn.plant,
        },
    }
}

/// The first `n` members of `range`.
pub fn members(range: FamilyRange, n: usize) -> Vec<FamilyMember> {
    (0..n).map(|i| member(range, i)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_member_is_its_seed_and_the_ranges_are_disjoint() {
        let a = member(FamilyRange::Development, 7);
        let b = member(FamilyRange::Development, 7);
        assert_eq!(a.params, b.params);
        assert_eq!(a.entry.model, b.entry.model);
        let t = member(FamilyRange::Test, 7);
        assert_eq!(t.seed, TEST_FIRST_SEED + 7);
        assert_ne!(a.entry.model, t.entry.model);
    }

    #[test]
    fn members_are_valid_and_span_the_documented_ranges() {
        let all: Vec<FamilyMember> = members(FamilyRange::Development, 300);
        let mut kinds = std::collections::BTreeSet::new();
        for m in &all {
            m.entry.validate().unwrap();
            let p = &m.params;
            kinds.insert(p.kind.clone());
            assert!((0.3..=10.0).contains(&p.omega_n_rad_s), "{p:?}");
            assert!((0.1..=3.0).contains(&p.reference_ratio), "{p:?}");
            assert!((0.2..=5.0).contains(&p.input_gain), "{p:?}");
            assert!(p.zeta <= 1.0, "{p:?}");
            let model = &m.entry.model;
            assert!((20.0..=120.0).contains(&model.duration_s));
            assert!((2..=4).contains(&model.n_x) && (1..=2).contains(&model.n_u));
        }
        assert_eq!(kinds.len(), 8, "{kinds:?}");
        assert!(all.iter().any(|m| m.params.gain_swing > 0.0));
        assert!(all.iter().any(|m| m.params.open_loop_unstable));
        assert!(all.iter().any(|m| m.params.zeta < 0.05));
    }

    /// In the states no input drives, `ẋ_d = f(x_d)`: an error there would
    /// be no controller's.
    #[test]
    fn references_are_consistent_where_no_input_acts() {
        for m in members(FamilyRange::Test, 100) {
            let times = (0..40).map(|k| 0.53 * k as f64);
            crate::model::assert_reference_consistent(&m.entry, times, 1e-9, 1e-9);
        }
    }

    /// The bound leaves the reference's peak command three times over.
    #[test]
    fn the_bound_is_three_times_the_peak_command() {
        let m = member(FamilyRange::Development, 3);
        let model = &m.entry.model;
        let period = slowest_period_s(&model.reference);
        let peak = peak_inputs(m.entry.plant.as_ref(), &model.reference, period);
        match model.u_max.as_ref().unwrap() {
            UMax::PerInput(v) => {
                for (u, p) in v.iter().zip(&peak) {
                    assert!((u - 3.0 * p.max(1e-3)).abs() < 1e-12);
                }
            }
            UMax::One(_) => panic!("per input"),
        }
    }
}
