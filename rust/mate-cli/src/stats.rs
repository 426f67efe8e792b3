//! Summary statistics of episode returns: mean, interquartile mean and a bootstrap CI.

use mate_envs::Rng;

/// Arithmetic mean (NaN for no values).
pub fn mean(x: &[f64]) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    x.iter().sum::<f64>() / x.len() as f64
}

/// Interquartile mean: the mean after cutting `floor(n/4)` values from each end (as
/// `scipy.stats.trim_mean(x, 0.25)`, the IQM of rliable).
pub fn iqm(x: &[f64]) -> f64 {
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    let cut = v.len() / 4;
    mean(&v[cut..v.len() - cut])
}

/// Percentile bootstrap confidence interval of the mean at `level` (e.g. 0.95).
pub fn bootstrap_ci(x: &[f64], level: f64, resamples: usize, seed: u64) -> (f64, f64) {
    if x.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mut rng = Rng::new(seed);
    let mut means: Vec<f64> = (0..resamples).map(|_| (0..x.len()).map(|_| x[rng.below(x.len())]).sum::<f64>() / x.len() as f64).collect();
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[((q * (resamples - 1) as f64).round() as usize).min(resamples - 1)];
    let tail = (1.0 - level) / 2.0;
    (at(tail), at(1.0 - tail))
}

/// The `p`-th percentile (0..=100) of `x`, nearest rank.
pub fn percentile(x: &[f64], p: f64) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    v[((p / 100.0 * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iqm_trims_a_quarter_each_side() {
        assert_eq!(iqm(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 100.0]), 4.5);
        assert_eq!(iqm(&[3.0]), 3.0);
        assert_eq!(mean(&[1.0, 2.0]), 1.5);
    }

    #[test]
    fn bootstrap_brackets_the_mean() {
        let x: Vec<f64> = (0..50).map(f64::from).collect();
        let (lo, hi) = bootstrap_ci(&x, 0.95, 2000, 0);
        assert!(lo < 24.5 && 24.5 < hi && hi - lo < 20.0, "{lo} {hi}");
        assert_eq!(bootstrap_ci(&[2.0, 2.0], 0.95, 100, 1), (2.0, 2.0));
        assert_eq!(percentile(&[1.0, 2.0, 3.0], 50.0), 2.0);
    }
}
