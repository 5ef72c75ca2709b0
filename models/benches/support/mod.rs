//! What the benchmarks share.

/// Median, 10th and 90th percentiles of `samples` (any unit; nearest rank).
pub fn percentiles(mut samples: Vec<f64>) -> (f64, f64, f64) {
    samples.sort_by(f64::total_cmp);
    let q = |f: f64| samples[((samples.len() - 1) as f64 * f).round() as usize];
    (q(0.5), q(0.1), q(0.9))
}
