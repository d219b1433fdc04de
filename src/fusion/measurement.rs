//! The measurement noise of a learned velocity, fitted on validation windows.
//!
//! A network's velocity errors at neighbouring samples are far from
//! independent: its windows overlap, and it errs the same way for seconds
//! (a speed it under-estimates stays under-estimated). A filter that takes
//! an update every [`super::run::UPDATE_PERIOD_S`] with the error's variance
//! as its noise counts one error many times, grows overconfident, and
//! bends its unobservable states (yaw, the gyro's z bias) to explain it.
//! The variance is therefore inflated by the error's integrated
//! autocorrelation at the update period, `1 + 2 Σ_k ρ(k Δ)`, the factor by
//! which correlated samples carry less information than independent ones
//! (the effective sample size of a time series), summed up to the first lag
//! whose correlation is no longer positive.

/// The longest lag summed \[updates\]: 20 s at 20 Hz, far beyond the
/// correlation of any error seen on EuRoC.
const MOST_LAGS: usize = 400;

/// The variance inflation of one axis's errors, one per window, where
/// windows `i` and `j > i` are `j - i` samples apart exactly when
/// `starts[j] - starts[i] == j - i` (windows of one recording, stride 1);
/// `lag` is the update period in samples. At least 1.
pub fn correlation_inflation(errors: &[f64], starts: &[usize], lag: usize) -> f64 {
    let n = errors.len().min(starts.len());
    if n < 2 || lag == 0 {
        return 1.0;
    }
    let mean = errors[..n].iter().sum::<f64>() / n as f64;
    let variance = errors[..n].iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n as f64;
    if variance <= 0.0 {
        return 1.0;
    }
    let mut sum = 0.0;
    for k in 1..=MOST_LAGS {
        let shift = k * lag;
        // Pairs `shift` samples apart inside one recording.
        let pairs: Vec<f64> = (0..n.saturating_sub(shift))
            .filter(|&i| starts[i + shift].checked_sub(starts[i]) == Some(shift))
            .map(|i| (errors[i] - mean) * (errors[i + shift] - mean))
            .collect();
        if pairs.is_empty() {
            break;
        }
        let rho = pairs.iter().sum::<f64>() / pairs.len() as f64 / variance;
        if rho <= 0.0 {
            break;
        }
        sum += rho;
    }
    1.0 + 2.0 * sum
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn white_errors_are_not_inflated_and_an_ar1_is_by_its_known_factor() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = 200_000;
        let white: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let starts: Vec<usize> = (0..n).collect();
        let factor = correlation_inflation(&white, &starts, 10);
        assert!(factor < 1.05, "{factor}");
        // e_t = a e_{t-1} + w_t: at lag L the correlation is a^L, so the factor
        // is 1 + 2 a^L / (1 - a^L).
        let a: f64 = 0.99;
        let mut e = 0.0;
        let ar1: Vec<f64> = white
            .iter()
            .map(|w| {
                e = a * e + w;
                e
            })
            .collect();
        let r = a.powi(10);
        let expected = 1.0 + 2.0 * r / (1.0 - r);
        let factor = correlation_inflation(&ar1, &starts, 10);
        assert!((factor / expected - 1.0).abs() < 0.15, "{factor} vs {expected}");
        // A constant bias in the errors changes nothing: the correlation is of
        // the errors about their mean.
        let biased: Vec<f64> = ar1.iter().map(|e| e + 5.0).collect();
        let shifted = correlation_inflation(&biased, &starts, 10);
        assert!((shifted / factor - 1.0).abs() < 1e-9, "{shifted} vs {factor}");
    }

    #[test]
    fn pairs_across_recordings_are_not_counted() {
        // Two recordings whose errors are each constant with opposite signs:
        // within one recording they are perfectly correlated, across they
        // would be anti-correlated.
        let errors: Vec<f64> = (0..200).map(|i| if i < 100 { 1.0 } else { -1.0 }).collect();
        let starts: Vec<usize> = (0..100).chain(0..100).collect();
        // Lags 10..90 stay inside one recording: rho = 1 for each of 9 lags.
        assert!((correlation_inflation(&errors, &starts, 10) - 19.0).abs() < 1e-9);
        assert_eq!(correlation_inflation(&[1.0], &[0], 10), 1.0);
    }

    #[test]
    fn no_update_period_is_no_inflation() {
        // A lag of 0 samples (an update every sample or faster) pairs each
        // error with itself: without the guard every "lag" would add 1.
        let errors = [0.3, -0.1, 0.7, 0.2];
        assert_eq!(correlation_inflation(&errors, &[0, 1, 2, 3], 0), 1.0);
    }
}
