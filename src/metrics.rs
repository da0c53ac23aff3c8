//! The paper's evaluation (section IV-C): NRMSE, Pearson correlation, settle
//! time, overall (OTE) and post-convergence (PCTE) tracking error, identifier
//! alignment, and max/mean/std over repetitions.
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
mod nullable {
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

/// Cosine between two vectors (flattened matrices); `None` if either is zero.
pub fn cosine(a: &[f64], b: &[f64]) -> Option<f64> {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let na = a.iter().map(|x| x * x).sum::<f64>().sqrt();
    let nb = b.iter().map(|x| x * x).sum::<f64>().sqrt();
    (na > 0.0 && nb > 0.0).then(|| dot / (na * nb))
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
}
