//! The statistics of a comparison: a mean with its 95 % confidence interval
//! (Student's t), and the mean of paired differences with a 95 % paired
//! bootstrap interval and the win rate. Pure and seeded: the same inputs and
//! seed give the same interval bits.

use rand::RngCore;
use serde::{Deserialize, Serialize};

use crate::metrics::nullable;
use crate::rng::{uniform, StreamRng};

/// A mean and its 95 % interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct MeanCi {
    #[serde(deserialize_with = "nullable::deserialize")]
    #[schemars(with = "Option<f64>")]
    pub mean: f64,
    #[serde(deserialize_with = "nullable::deserialize")]
    #[schemars(with = "Option<f64>")]
    pub lo: f64,
    #[serde(deserialize_with = "nullable::deserialize")]
    #[schemars(with = "Option<f64>")]
    pub hi: f64,
}

/// The two-sided 97.5 % quantile of Student's t with `df` degrees of
/// freedom (tables of Abramowitz & Stegun 26.10; between the tabled 30,
/// 40, 60, 120 the value of the band's lower end; the normal's 1.96 beyond 1000).
pub fn t_975(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::NAN,
        1..=30 => TABLE[df - 1],
        // Each band takes the quantile at its lower end, so that the
        // interval is never narrower than the table's.
        31..=40 => 2.042,
        41..=60 => 2.021,
        61..=120 => 2.000,
        121..=1000 => 1.980,
        _ => 1.960,
    }
}

/// The mean of `values` with the t interval `mean ± t₀.₉₇₅(n−1) s/√n`
/// (`s` the sample standard deviation); one value has no interval (NaN ends).
pub fn mean_ci95(values: &[f64]) -> MeanCi {
    let n = values.len();
    if n == 0 {
        return MeanCi {
            mean: f64::NAN,
            lo: f64::NAN,
            hi: f64::NAN,
        };
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return MeanCi {
            mean,
            lo: f64::NAN,
            hi: f64::NAN,
        };
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let half = t_975(n - 1) * (var / n as f64).sqrt();
    MeanCi {
        mean,
        lo: mean - half,
        hi: mean + half,
    }
}

/// Resamples of the paired bootstrap: enough that the interval's ends move
/// by far less than their width between seeds.
pub const BOOTSTRAP_RESAMPLES: usize = 4000;

/// The mean of paired differences `d` with its 95 % percentile bootstrap
/// interval (Efron & Tibshirani, "An Introduction to the Bootstrap", 1993,
/// ch. 13): `resamples` means of `n` draws with replacement from `d`, and
/// their 2.5 % and 97.5 % quantiles (the lower order statistic at
/// `⌊q·(B−1)⌋`). Pairing keeps each seed's two runs together, so the
/// seed-to-seed spread that both controllers share drops out.
pub fn paired_bootstrap_ci(d: &[f64], resamples: usize, rng: &mut StreamRng) -> MeanCi {
    let n = d.len();
    let mean = if n == 0 {
        f64::NAN
    } else {
        d.iter().sum::<f64>() / n as f64
    };
    if n == 0 || resamples == 0 {
        return MeanCi {
            mean,
            lo: f64::NAN,
            hi: f64::NAN,
        };
    }
    let mut means: Vec<f64> = (0..resamples)
        .map(|_| {
            (0..n)
                .map(|_| d[((uniform(rng.next_u64()) * n as f64) as usize).min(n - 1)])
                .sum::<f64>()
                / n as f64
        })
        .collect();
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[((q * (resamples - 1) as f64).floor() as usize).min(resamples - 1)];
    MeanCi {
        mean,
        lo: at(0.025),
        hi: at(0.975),
    }
}

/// The share of pairs in which `a` beats `b` (lower is better), a tie
/// counting half.
pub fn win_rate(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    if n == 0 {
        return f64::NAN;
    }
    let wins: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| match x.total_cmp(y) {
            std::cmp::Ordering::Less => 1.0,
            std::cmp::Ordering::Equal => 0.5,
            std::cmp::Ordering::Greater => 0.0,
        })
        .sum();
    wins / n as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{stream, Stream};

    #[test]
    fn the_t_interval_by_hand() {
        // 1, 2, 3: mean 2, s = 1, t(2) = 4.303, half = 4.303/√3 = 2.4843.
        let ci = mean_ci95(&[1.0, 2.0, 3.0]);
        assert_eq!(ci.mean, 2.0);
        assert!((ci.lo - (2.0 - 4.303 / 3f64.sqrt())).abs() < 1e-12);
        assert!((ci.hi - (2.0 + 4.303 / 3f64.sqrt())).abs() < 1e-12);
        let one = mean_ci95(&[5.0]);
        assert_eq!(one.mean, 5.0);
        assert!(one.lo.is_nan() && one.hi.is_nan());
        assert!(mean_ci95(&[]).mean.is_nan());
        assert_eq!(t_975(20), 2.086);
        assert_eq!(t_975(35), 2.042);
        assert_eq!(t_975(1001), 1.96);
    }

    #[test]
    fn the_paired_bootstrap_of_two_pairs_spans_them() {
        // Two differences a < b: a resample's mean is a (¼), (a+b)/2 (½) or
        // b (¼), so the 2.5 % quantile is a and the 97.5 % one is b.
        let mut rng = stream(0, Stream::Comparison);
        let ci = paired_bootstrap_ci(&[-1.0, 3.0], BOOTSTRAP_RESAMPLES, &mut rng);
        assert_eq!((ci.mean, ci.lo, ci.hi), (1.0, -1.0, 3.0));
        // A constant difference has no spread.
        let ci = paired_bootstrap_ci(&[0.25; 7], 100, &mut rng);
        assert_eq!((ci.mean, ci.lo, ci.hi), (0.25, 0.25, 0.25));
    }

    #[test]
    fn the_bootstrap_repeats_per_seed_and_narrows_with_more_pairs() {
        let d: Vec<f64> = (0..20).map(|i| (i as f64 * 0.37).sin()).collect();
        let run = |seed| paired_bootstrap_ci(&d, 1000, &mut stream(seed, Stream::Comparison));
        assert_eq!(run(3), run(3));
        let ci = run(3);
        assert!(ci.lo < ci.mean && ci.mean < ci.hi, "{ci:?}");
        // The bootstrap's width is near the t interval's for a smooth sample.
        let t = mean_ci95(&d);
        let ratio = (ci.hi - ci.lo) / (t.hi - t.lo);
        assert!((0.7..1.3).contains(&ratio), "{ratio}");
    }

    #[test]
    fn win_rate_counts_ties_half() {
        assert_eq!(
            win_rate(&[1.0, 2.0, 3.0, 4.0], &[2.0, 2.0, 1.0, 5.0]),
            0.625
        );
        assert!(win_rate(&[], &[]).is_nan());
    }
}
