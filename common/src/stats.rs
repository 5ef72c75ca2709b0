//! Order statistics of measured samples (latencies, timings), for reports and benchmarks.

use serde::{Deserialize, Serialize};

/// The spread of a set of samples (same unit as the samples).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    /// Samples.
    pub n: usize,
    /// Median.
    pub p50: f64,
    /// 10th percentile.
    pub p10: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest sample.
    pub max: f64,
}

impl Spread {
    /// The spread of `samples` (nearest-rank percentiles), `None` if there are none or
    /// one is not finite.
    pub fn of(samples: &[f64]) -> Option<Self> {
        if samples.is_empty() || samples.iter().any(|x| !x.is_finite()) {
            return None;
        }
        let mut s = samples.to_vec();
        s.sort_by(f64::total_cmp);
        let q = |f: f64| s[((s.len() - 1) as f64 * f).round() as usize];
        Some(Self { n: s.len(), p50: q(0.5), p10: q(0.1), p90: q(0.9), p99: q(0.99), max: s[s.len() - 1] })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_percentiles() {
        let v: Vec<f64> = (1..=101).map(f64::from).collect();
        let s = Spread::of(&v).expect("samples");
        assert_eq!((s.n, s.p50, s.p10, s.p90, s.p99, s.max), (101, 51.0, 11.0, 91.0, 100.0, 101.0));
        assert!(Spread::of(&[]).is_none());
        assert!(Spread::of(&[1.0, f64::NAN]).is_none());
    }
}
