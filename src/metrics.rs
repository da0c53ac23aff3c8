//! The paper's evaluation (section IV-C): NRMSE, Pearson correlation, settle
//! time, overall (OTE) and post-convergence (PCTE) tracking error, identifier
//! alignment, and max/mean/std over repetitions; and a synchronous machine's
//! own terms ([`VsmCase`]: frequency error, RoCoF, time in band, angle error,
//! loss of synchronism), since NRMSE and PCC of a constant reference say
//! nothing ([`MetricsKind`] says which terms a run is judged in).
//!
//! Trajectories are row-major: sample `i`, state `j` at `[i * n + j]`.

use serde::{Deserialize, Serialize};

/// Band of the settle time: 5 % of each state's desired range.
pub const SETTLE_BAND: f64 = 0.05;

/// `sqrt(1/(nN) Σ_i Σ_j (y_ij − ŷ_ij)²) / (1/n Σ_j (max_i y_ij − min_i y_ij))`,
/// `y` the actual states, `ŷ` the desired ones (paper eq. NRMSE).
pub fn nrmse(y: &[f64], y_hat: &[f64], n: usize) -> f64 {
    let samples = y.len() / n;
    let sq: f64 = y.iter().zip(y_hat).map(|(a, b)| (a - b) * (a - b)).sum();
    let rms = (sq / (n * samples) as f64).sqrt();
    let mean_range: f64 = (0..n).map(|j| range(y, n, j)).sum::<f64>() / n as f64;
    rms / mean_range
}

/// Pearson correlation of actual vs desired per state, averaged over the
/// states where both vary (a constant series has no correlation).
pub fn pcc(y: &[f64], y_hat: &[f64], n: usize) -> f64 {
    let samples = (y.len() / n) as f64;
    let mut total = 0.0;
    let mut counted = 0;
    for j in 0..n {
        let col = |s: &[f64]| s.iter().skip(j).step_by(n).copied().collect::<Vec<f64>>();
        let (a, b) = (col(y), col(y_hat));
        let (ma, mb) = (
            a.iter().sum::<f64>() / samples,
            b.iter().sum::<f64>() / samples,
        );
        let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
        for (x, z) in a.iter().zip(&b) {
            sab += (x - ma) * (z - mb);
            saa += (x - ma) * (x - ma);
            sbb += (z - mb) * (z - mb);
        }
        if saa > 0.0 && sbb > 0.0 {
            total += sab / (saa * sbb).sqrt();
            counted += 1;
        }
    }
    if counted == 0 {
        f64::NAN
    } else {
        total / counted as f64
    }
}

fn range(y: &[f64], n: usize, j: usize) -> f64 {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in y.iter().skip(j).step_by(n) {
        lo = lo.min(*v);
        hi = hi.max(*v);
    }
    hi - lo
}

/// The earliest sample time after which every state's `|y_j − ŷ_j|` stays
/// within `band` × (range of `ŷ_j` over the run); `None` if never.
/// A state whose reference is constant gets the band of `band_floor`.
pub fn settle_time(
    t: &[f64],
    y: &[f64],
    y_hat: &[f64],
    n: usize,
    band: f64,
    band_floor: f64,
) -> Option<f64> {
    let tol: Vec<f64> = (0..n)
        .map(|j| (band * range(y_hat, n, j)).max(band_floor))
        .collect();
    let mut first_inside: Option<usize> = None;
    for i in 0..t.len() {
        let inside = (0..n).all(|j| (y[i * n + j] - y_hat[i * n + j]).abs() <= tol[j]);
        match (inside, first_inside) {
            (true, None) => first_inside = Some(i),
            (false, _) => first_inside = None,
            _ => {}
        }
    }
    first_inside.map(|i| t[i])
}

/// A figure that JSON writes as `null` when it is not finite (a window of
/// zero range has no NRMSE, one sample no PCC), read back as NaN, so that a
/// file holding one still reads.
pub(crate) mod nullable {
    use serde::{Deserialize, Deserializer};

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// NRMSE and PCC over one window; `null` in JSON when undefined (a window
/// whose actual signal does not vary, e.g. a run that settles at its last step).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Accuracy {
    #[serde(deserialize_with = "nullable::deserialize")]
    #[schemars(with = "Option<f64>")]
    pub nrmse: f64,
    #[serde(deserialize_with = "nullable::deserialize")]
    #[schemars(with = "Option<f64>")]
    pub pcc: f64,
}

impl Accuracy {
    pub fn of(y: &[f64], y_hat: &[f64], n: usize) -> Self {
        Self {
            nrmse: nrmse(y, y_hat, n),
            pcc: pcc(y, y_hat, n),
        }
    }
}

/// The paper's tracking metrics of one run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct TrackingMetrics {
    /// Overall tracking error: the whole run.
    pub ote: Accuracy,
    /// Post-convergence tracking error: from the settle time to the end, or the
    /// last half of the run when it never settled.
    pub pcte: Accuracy,
    pub settle_s: Option<f64>,
    pub settled: bool,
}

impl TrackingMetrics {
    pub fn of(t: &[f64], y: &[f64], y_hat: &[f64], n: usize) -> Self {
        let settle_s = settle_time(t, y, y_hat, n, SETTLE_BAND, 0.0);
        let from = match settle_s {
            Some(ts) => t.iter().position(|v| *v >= ts).unwrap_or(0),
            None => t.len() / 2,
        };
        Self {
            ote: Accuracy::of(y, y_hat, n),
            pcte: Accuracy::of(&y[from * n..], &y_hat[from * n..], n),
            settle_s,
            settled: settle_s.is_some(),
        }
    }
}

/// Which terms a run is judged in. A model that tracks a signal is judged by
/// the paper's NRMSE and PCC; a synchronous machine (state `[δ, ω]`: power
/// angle in rad, frequency in Hz) holds a constant frequency and angle, where
/// NRMSE is normalised by the state's own excursion and PCC is undefined, so
/// it is judged by [`VsmCase`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum MetricsKind {
    #[default]
    Tracking,
    /// A synchronous machine whose frequency should hold `nominal_hz`.
    Synchronous { nominal_hz: f64 },
}

/// ω must return within this band of its nominal value and stay there (the
/// time in band counts the samples inside it).
pub const VSM_BAND_HZ: f64 = 0.05;

/// The RoCoF is the frequency's change over this window, divided by it: one
/// step's jump (a lost command, 1 ms) does not set it, as in the rolling
/// windows of 100–500 ms that grid codes measure RoCoF over.
pub const ROCOF_WINDOW_S: f64 = 0.1;

/// `max |v − about|` (0 for no samples; NaN samples are skipped).
pub fn max_abs_dev(values: &[f64], about: f64) -> f64 {
    values.iter().map(|v| (v - about).abs()).fold(0.0, f64::max)
}

/// The index where the last quarter of `len` samples starts.
pub fn last_quarter_start(len: usize) -> usize {
    len - len / 4
}

/// The largest rate of change of `omega` over any window of `window_s`:
/// `max_i |ω(t_j) − ω(t_i)| / (t_j − t_i)`, `t_j` the first sample at least
/// `window_s` after `t_i`. A run shorter than the window gives the rate over
/// its whole span; fewer than two samples give 0.
pub fn rocof_max(t: &[f64], omega: &[f64], window_s: f64) -> f64 {
    let n = t.len().min(omega.len());
    if n < 2 {
        return 0.0;
    }
    let rate = |i: usize, j: usize| (omega[j] - omega[i]).abs() / (t[j] - t[i]);
    if t[n - 1] - t[0] < window_s {
        return rate(0, n - 1);
    }
    let mut best = 0.0f64;
    let mut j = 0;
    for i in 0..n {
        while j < n && t[j] - t[i] < window_s {
            j += 1;
        }
        if j == n {
            break;
        }
        best = best.max(rate(i, j));
    }
    best
}

/// The share of samples with `|v − about| ≤ band` (0 for no samples).
pub fn share_in_band(values: &[f64], about: f64, band: f64) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let inside = values.iter().filter(|v| (*v - about).abs() <= band).count();
    inside as f64 / values.len() as f64
}

/// A synchronous machine's run in its own terms. Frequency error is
/// `|ω − nominal|`; angle error `|δ − δ_d|`, `δ_d` the reference's angle;
/// "last quarter" is the last quarter of the run's samples.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct VsmCase {
    /// max |ω − nominal| over the run, Hz.
    pub max_dev_hz: f64,
    /// max |ω − nominal| over the last quarter of the run, Hz.
    pub final_dev_hz: f64,
    /// Earliest time after which |ω − nominal| stays within [`VSM_BAND_HZ`];
    /// `null` if never (or the run ended early).
    pub settle_s: Option<f64>,
    /// max |dω/dt| in Hz/s, the change over [`ROCOF_WINDOW_S`] windows.
    pub rocof_max_hz_s: f64,
    /// Share of the run's samples with |ω − nominal| ≤ [`VSM_BAND_HZ`] (0–1).
    pub in_band_share: f64,
    /// max |δ − δ_d| over the run, rad.
    pub angle_err_max_rad: f64,
    /// max |δ − δ_d| over the last quarter, rad.
    pub angle_err_final_rad: f64,
    /// The machine slipped a pole (|δ − δ_d| > π at some sample) or the run
    /// did not finish (it diverged or was stopped).
    pub lost_sync: bool,
}

impl VsmCase {
    /// From the samples of a run of a machine with state `[δ, ω]` (row-major,
    /// `n_x` states per sample, the reference's `δ_d` in `x_d`); a run that
    /// did not finish never settled and lost synchronism.
    pub fn of_signals(
        t: &[f64],
        x: &[f64],
        x_d: &[f64],
        n_x: usize,
        finished: bool,
        nominal_hz: f64,
    ) -> Self {
        let state =
            |s: &[f64], j: usize| s.iter().skip(j).step_by(n_x).copied().collect::<Vec<f64>>();
        let omega = state(x, 1);
        let angle_err: Vec<f64> = state(x, 0)
            .iter()
            .zip(state(x_d, 0))
            .map(|(d, d_ref)| (d - d_ref).abs())
            .collect();
        let nominal = vec![nominal_hz; omega.len()];
        let q = last_quarter_start(omega.len());
        let slipped = angle_err.iter().any(|e| *e > std::f64::consts::PI);
        Self {
            max_dev_hz: max_abs_dev(&omega, nominal_hz),
            final_dev_hz: max_abs_dev(&omega[q..], nominal_hz),
            settle_s: settle_time(t, &omega, &nominal, 1, 0.0, VSM_BAND_HZ).filter(|_| finished),
            rocof_max_hz_s: rocof_max(t, &omega, ROCOF_WINDOW_S),
            in_band_share: share_in_band(&omega, nominal_hz, VSM_BAND_HZ),
            angle_err_max_rad: max_abs_dev(&angle_err, 0.0),
            angle_err_final_rad: max_abs_dev(&angle_err[q.min(angle_err.len())..], 0.0),
            lost_sync: slipped || !finished,
        }
    }

    /// The worst of several runs: the largest errors and RoCoF, the smallest
    /// time in band, the latest settle (never, if one never settles), lost
    /// if one lost synchronism.
    pub fn worst(cases: &[VsmCase]) -> Self {
        let max = |f: fn(&VsmCase) -> f64| cases.iter().map(f).fold(0.0, f64::max);
        VsmCase {
            max_dev_hz: max(|c| c.max_dev_hz),
            final_dev_hz: max(|c| c.final_dev_hz),
            settle_s: cases
                .iter()
                .map(|c| c.settle_s)
                .try_fold(0.0f64, |acc, s| s.map(|s| acc.max(s))),
            rocof_max_hz_s: max(|c| c.rocof_max_hz_s),
            in_band_share: cases.iter().map(|c| c.in_band_share).fold(1.0, f64::min),
            angle_err_max_rad: max(|c| c.angle_err_max_rad),
            angle_err_final_rad: max(|c| c.angle_err_final_rad),
            lost_sync: cases.iter().any(|c| c.lost_sync),
        }
    }

    /// In band and in step: the last quarter within [`VSM_BAND_HZ`] and no
    /// loss of synchronism.
    pub fn holds(&self) -> bool {
        self.final_dev_hz <= VSM_BAND_HZ && !self.lost_sync
    }
}

/// One line for people: the frequency error, RoCoF, time in band, angle
/// error and whether the machine kept synchronism.
impl std::fmt::Display for VsmCase {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "frequency error max {:.3} Hz, last quarter {:.4} Hz; RoCoF {:.2} Hz/s; \
             in band {:.1} %; angle error max {:.3} rad, last quarter {:.3} rad; {}",
            self.max_dev_hz,
            self.final_dev_hz,
            self.rocof_max_hz_s,
            100.0 * self.in_band_share,
            self.angle_err_max_rad,
            self.angle_err_final_rad,
            if self.lost_sync {
                "LOST SYNCHRONISM"
            } else {
                "in synchronism"
            }
        )
    }
}

/// Cosine between two vectors (flattened matrices); `None` if either is zero.
pub fn cosine(a: &[f64], b: &[f64]) -> Option<f64> {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let na = a.iter().map(|x| x * x).sum::<f64>().sqrt();
    let nb = b.iter().map(|x| x * x).sum::<f64>().sqrt();
    (na > 0.0 && nb > 0.0).then(|| dot / (na * nb))
}

/// Control effort `∫‖u‖² dt` of commands held over steps of `dt_s`
/// (row-major, `n_u` per step): `Σ_k ‖u_k‖² Δt`.
pub fn control_effort(u: &[f64], dt_s: f64) -> f64 {
    u.iter().map(|v| v * v).sum::<f64>() * dt_s
}

/// Mean cosine between the identifier's `ĝ` and the true `g` along a run
/// (each sample flattened to `m` numbers); samples where either is zero are skipped.
pub fn alignment(g_hat: &[f64], g: &[f64], m: usize) -> f64 {
    let cosines: Vec<f64> = g_hat
        .chunks(m)
        .zip(g.chunks(m))
        .filter_map(|(a, b)| cosine(a, b))
        .collect();
    if cosines.is_empty() {
        f64::NAN
    } else {
        cosines.iter().sum::<f64>() / cosines.len() as f64
    }
}

/// Max, mean and (population) standard deviation over repetitions, as in the
/// paper's Table "tab:eval1".
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Stat {
    #[serde(deserialize_with = "nullable::deserialize")]
    #[schemars(with = "Option<f64>")]
    pub max: f64,
    #[serde(deserialize_with = "nullable::deserialize")]
    #[schemars(with = "Option<f64>")]
    pub mean: f64,
    #[serde(deserialize_with = "nullable::deserialize")]
    #[schemars(with = "Option<f64>")]
    pub std: f64,
}

impl Stat {
    pub fn of(values: &[f64]) -> Self {
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
        Self {
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            mean,
            std: var.sqrt(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undefined_figures_are_null_in_json_and_read_back() {
        let a = Accuracy {
            nrmse: f64::INFINITY,
            pcc: f64::NAN,
        };
        let json = serde_json::to_string(&a).unwrap();
        assert_eq!(json, r#"{"nrmse":null,"pcc":null}"#);
        let back: Accuracy = serde_json::from_str(&json).unwrap();
        assert!(back.nrmse.is_nan() && back.pcc.is_nan());
        let s: Stat = serde_json::from_str(r#"{"max":null,"mean":1.5,"std":0}"#).unwrap();
        assert!(s.max.is_nan() && s.mean == 1.5);
    }

    #[test]
    fn nrmse_by_hand() {
        // Two states, two samples. Errors: (1, 0), (0, 2) → Σe² = 5, rms = sqrt(5/4).
        // Ranges of y: state 0: 3 − 1 = 2, state 1: 4 − 0 = 4 → mean range 3.
        let y = [1.0, 0.0, 3.0, 4.0];
        let y_hat = [0.0, 0.0, 3.0, 2.0];
        let expected = (5.0f64 / 4.0).sqrt() / 3.0;
        assert!((nrmse(&y, &y_hat, 2) - expected).abs() < 1e-15);
        assert_eq!(nrmse(&y_hat, &y_hat, 2), 0.0);
    }

    #[test]
    fn pcc_by_hand() {
        // State 0: y = [1,2,3], ŷ = [2,4,6] → r = 1. State 1: y = [1,2,3], ŷ = [3,2,1] → r = −1.
        let y = [1.0, 1.0, 2.0, 2.0, 3.0, 3.0];
        let y_hat = [2.0, 3.0, 4.0, 2.0, 6.0, 1.0];
        assert!(pcc(&y, &y_hat, 2).abs() < 1e-15);
        // One state, y = [1,2,3,4], ŷ = [1,3,2,4]: cov = 4, var = 5 each → r = 0.8.
        let r = pcc(&[1.0, 2.0, 3.0, 4.0], &[1.0, 3.0, 2.0, 4.0], 1);
        assert!((r - 0.8).abs() < 1e-15, "{r}");
        // A constant state is skipped.
        let r = pcc(
            &[1.0, 5.0, 2.0, 5.0, 3.0, 5.0],
            &[1.0, 5.0, 3.0, 5.0, 2.0, 5.0],
            2,
        );
        assert!((r - 0.5).abs() < 1e-15, "{r}");
    }

    #[test]
    fn settle_time_by_hand() {
        // Reference ranges from 0 to 10 → band 0.5. Error 2, 0.1, 0.6, 0.4, 0.2.
        let t = [0.0, 1.0, 2.0, 3.0, 4.0];
        let y_hat = [0.0, 10.0, 5.0, 5.0, 5.0];
        let y = [2.0, 10.1, 5.6, 5.4, 5.2];
        assert_eq!(settle_time(&t, &y, &y_hat, 1, 0.05, 0.0), Some(3.0));
        // An excursion at the last sample: never settled.
        let y = [2.0, 10.1, 5.6, 5.4, 5.9];
        assert_eq!(settle_time(&t, &y, &y_hat, 1, 0.05, 0.0), None);
    }

    #[test]
    fn pcte_starts_at_the_settle_time_or_covers_the_last_half() {
        let t = [0.0, 1.0, 2.0, 3.0];
        let y_hat = [0.0, 1.0, 0.0, 1.0];
        let y = [5.0, 1.0, 0.0, 1.0];
        let m = TrackingMetrics::of(&t, &y, &y_hat, 1);
        assert_eq!(m.settle_s, Some(1.0));
        assert!(m.settled);
        assert_eq!(m.pcte.nrmse, 0.0);
        assert!((m.pcte.pcc - 1.0).abs() < 1e-15);
        // OTE: Σe² = 25 over 4 samples → rms 2.5; range of y is 5 → 0.5.
        assert!((m.ote.nrmse - 0.5).abs() < 1e-15);
        let y = [0.0, 1.0, 0.0, 3.0];
        let m = TrackingMetrics::of(&t, &y, &y_hat, 1);
        assert!(!m.settled && m.settle_s.is_none());
        // Last half: samples 2, 3 with errors 0, 2 → rms sqrt(2); range 3 → sqrt(2)/3.
        assert!((m.pcte.nrmse - 2f64.sqrt() / 3.0).abs() < 1e-15);
    }

    #[test]
    fn alignment_by_hand() {
        // cos([1,0],[1,0]) = 1, cos([1,1],[0,1]) = 1/√2, a zero ĝ is skipped.
        let g_hat = [1.0, 0.0, 1.0, 1.0, 0.0, 0.0];
        let g = [1.0, 0.0, 0.0, 1.0, 3.0, 1.0];
        let a = alignment(&g_hat, &g, 2);
        assert!((a - (1.0 + 0.5f64.sqrt()) / 2.0).abs() < 1e-15);
        assert!((cosine(&[1.0, 2.0], &[-2.0, -4.0]).unwrap() + 1.0).abs() < 1e-15);
        assert_eq!(cosine(&[0.0, 0.0], &[1.0, 0.0]), None);
    }

    #[test]
    fn stat_by_hand() {
        let s = Stat::of(&[1.0, 2.0, 3.0, 6.0]);
        assert_eq!(s.max, 6.0);
        assert_eq!(s.mean, 3.0);
        // population variance: (4 + 1 + 0 + 9) / 4 = 3.5
        assert!((s.std - 3.5f64.sqrt()).abs() < 1e-15);
    }

    #[test]
    fn frequency_figures_by_hand() {
        assert!((max_abs_dev(&[50.0, 50.3, 49.6, 50.1], 50.0) - 0.4).abs() < 1e-12);
        assert_eq!(max_abs_dev(&[], 50.0), 0.0);
        // 8 samples: the last quarter is samples 6 and 7.
        assert_eq!(last_quarter_start(8), 6);
        assert_eq!(last_quarter_start(3), 3);
        // |v − 50| ≤ 0.05 at 50.0, 50.05 (on the edge), 49.97: 3 of 5.
        let share = share_in_band(&[50.0, 50.05, 49.97, 50.2, 48.0], 50.0, 0.05);
        assert!((share - 0.6).abs() < 1e-15, "{share}");
        assert_eq!(share_in_band(&[], 50.0, 0.05), 0.0);
    }

    #[test]
    fn rocof_is_the_largest_change_over_a_window() {
        // Samples every 0.05 s; window 0.1 s pairs sample i with i + 2.
        let t = [0.0, 0.05, 0.1, 0.15, 0.2, 0.25];
        // A one-sample spike of 1 Hz at 0.1 s: over 0.1 s it moves 1 Hz → 10 Hz/s,
        // where one sample's difference would read 20 Hz/s.
        let omega = [50.0, 50.0, 51.0, 50.0, 50.0, 50.0];
        assert!((rocof_max(&t, &omega, 0.1) - 10.0).abs() < 1e-9);
        // A ramp of 2 Hz/s reads 2 Hz/s.
        let ramp: Vec<f64> = t.iter().map(|t| 50.0 - 2.0 * t).collect();
        assert!((rocof_max(&t, &ramp, 0.1) - 2.0).abs() < 1e-9);
        // Shorter than the window: the whole span, 0.5 Hz over 0.05 s.
        assert!((rocof_max(&t[..2], &[50.0, 50.5], 0.1) - 10.0).abs() < 1e-9);
        assert_eq!(rocof_max(&[0.0], &[50.0], 0.1), 0.0);
    }

    #[test]
    fn vsm_case_by_hand() {
        // 8 samples of [δ, ω], δ_d = 0.5, dt 0.1 s.
        let t: Vec<f64> = (0..8).map(|k| k as f64 * 0.1).collect();
        let delta = [0.5, 0.9, 1.0, 0.7, 0.6, 0.55, 0.52, 0.48];
        let omega = [50.0, 50.4, 50.2, 50.1, 50.04, 50.03, 50.01, 49.98];
        let x: Vec<f64> = delta
            .iter()
            .zip(&omega)
            .flat_map(|(d, w)| [*d, *w])
            .collect();
        let x_d: Vec<f64> = (0..8).flat_map(|_| [0.5, 50.0]).collect();
        let c = VsmCase::of_signals(&t, &x, &x_d, 2, true, 50.0);
        assert!((c.max_dev_hz - 0.4).abs() < 1e-12, "{c:?}");
        // Last quarter: samples 6, 7 → max(0.01, 0.02).
        assert!((c.final_dev_hz - 0.02).abs() < 1e-12, "{c:?}");
        // Inside 0.05 from sample 4 (t = 0.4) on; before it, 50.1 at 0.3 s.
        assert_eq!(c.settle_s, Some(t[4]));
        // 5 of 8 samples in band: 50.0, 50.04, 50.03, 50.01, 49.98.
        assert!((c.in_band_share - 5.0 / 8.0).abs() < 1e-15);
        // Window 0.1 s = one sample here: the largest step is 0.4 Hz in 0.1 s.
        assert!((c.rocof_max_hz_s - 4.0).abs() < 1e-9, "{c:?}");
        assert!((c.angle_err_max_rad - 0.5).abs() < 1e-12);
        assert!((c.angle_err_final_rad - 0.02).abs() < 1e-12);
        assert!(!c.lost_sync && c.holds());

        // A pole slip (δ 4 rad past δ_d) loses synchronism; so does an early end.
        let mut slipping = x.clone();
        slipping[2 * 3] = 4.6;
        assert!(VsmCase::of_signals(&t, &slipping, &x_d, 2, true, 50.0).lost_sync);
        let ended = VsmCase::of_signals(&t, &x, &x_d, 2, false, 50.0);
        assert!(ended.lost_sync && ended.settle_s.is_none() && !ended.holds());

        let w = VsmCase::worst(&[c, ended]);
        assert_eq!(w.settle_s, None);
        assert!(w.lost_sync);
        assert_eq!(w.in_band_share, c.in_band_share);
        assert_eq!(w.max_dev_hz, c.max_dev_hz);
    }

    #[test]
    fn control_effort_by_hand() {
        // Two inputs over three steps of 0.1 s: (1+4) + (0+9) + (1+1) = 16.
        let u = [1.0, 2.0, 0.0, -3.0, 1.0, -1.0];
        assert!((control_effort(&u, 0.1) - 1.6).abs() < 1e-12);
        assert_eq!(control_effort(&[], 0.1), 0.0);
    }
}
