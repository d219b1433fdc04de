//! The trajectory metrics the learned inertial-odometry field reports
//! (AirIO's `evaluation/evaluate_motion.py`, see `LEARNED_IO.md`), computed
//! on kanodo's chained trajectory so they can be checked with evo on the
//! exported TUM files:
//!
//! - ATE: RMSE of the position error over every trajectory point, with no
//!   alignment, integrating from the true start (`evo_ape tum gt est`).
//! - RTE(h): RMSE, over every start point i, of the error of the
//!   displacement from point i to point i + d, where d is the number of
//!   trajectory steps that spans h seconds
//!   (`evo_rpe tum gt est --delta d --delta_unit f --all_pairs`; evo's
//!   translation error equals |dp_hat - dp| here because the exported
//!   attitude is the ground truth's).

use super::Trajectory;

/// Root mean square of the position error over every point of `trajectory`,
/// its anchor (error 0) included, as evo counts every pose of the file.
pub fn absolute_trajectory_error(trajectory: &Trajectory) -> f64 {
    let n = trajectory.drift_m.len() as f64;
    (trajectory.drift_m.iter().map(|d| d * d).sum::<f64>() / n).sqrt()
}

/// Root mean square, over every start point i with i + `steps` inside the
/// trajectory, of `|(p_hat[i+steps] - p_hat[i]) - (p[i+steps] - p[i])|`;
/// `None` when the trajectory is too short to hold one such pair.
pub fn relative_trajectory_error(trajectory: &Trajectory, steps: usize) -> Option<f64> {
    let points = trajectory.estimated.len();
    if steps == 0 || points <= steps {
        return None;
    }
    let pairs = points - steps;
    let sum: f64 = (0..pairs)
        .map(|i| {
            let j = i + steps;
            (0..3)
                .map(|axis| {
                    let estimated = trajectory.estimated[j][axis] - trajectory.estimated[i][axis];
                    let truth = trajectory.truth[j][axis] - trajectory.truth[i][axis];
                    (estimated - truth).powi(2)
                })
                .sum::<f64>()
        })
        .sum();
    Some((sum / pairs as f64).sqrt())
}

/// The number of trajectory steps of `step_s` seconds each whose span is
/// closest to `horizon_s` (at least one): 111 steps of 45 ms for 5 s with
/// W = 10 at 200 Hz. This is the `--delta` to give `evo_rpe`.
pub fn steps_spanning(horizon_s: f64, step_s: f64) -> usize {
    ((horizon_s / step_s).round() as usize).max(1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::Integration;

    fn trajectory(estimated: Vec<[f64; 3]>, truth: Vec<[f64; 3]>) -> Trajectory {
        let drift_m = estimated
            .iter()
            .zip(&truth)
            .map(|(e, t)| (0..3).map(|a| (e[a] - t[a]).powi(2)).sum::<f64>().sqrt())
            .collect();
        Trajectory {
            integration: Integration::Chained,
            sample_indices: (0..estimated.len()).collect(),
            estimated,
            truth,
            drift_m,
        }
    }

    /// Truth moves 1 m along x per step; the estimate moves 1 m along x and
    /// 0.5 m along y per step, so every step is 0.5 m off.
    fn sideways_drift() -> Trajectory {
        let truth = (0..5).map(|i| [i as f64, 0.0, 0.0]).collect();
        let estimated = (0..5).map(|i| [i as f64, 0.5 * i as f64, 0.0]).collect();
        trajectory(estimated, truth)
    }

    #[test]
    fn ate_is_the_rmse_of_position_error_with_the_anchor_counted() {
        // Errors 0, 0.5, 1, 1.5, 2: mean square (0 + 0.25 + 1 + 2.25 + 4) / 5 = 1.5.
        let ate = absolute_trajectory_error(&sideways_drift());
        assert!((ate - 1.5f64.sqrt()).abs() < 1e-15, "{ate}");
    }

    #[test]
    fn rte_is_the_rmse_of_displacement_errors_over_every_start_point() {
        let t = sideways_drift();
        // Over 2 steps every displacement is 1 m off sideways (3 start points).
        assert!((relative_trajectory_error(&t, 2).unwrap() - 1.0).abs() < 1e-15);
        // Over 1 step: 0.5 m for each of the 4 start points.
        assert!((relative_trajectory_error(&t, 1).unwrap() - 0.5).abs() < 1e-15);
        // A single pair (0, 4): 2 m.
        assert!((relative_trajectory_error(&t, 4).unwrap() - 2.0).abs() < 1e-15);
        assert_eq!(relative_trajectory_error(&t, 5), None);
        assert_eq!(relative_trajectory_error(&t, 0), None);
    }

    #[test]
    fn rte_ignores_an_offset_that_ate_counts() {
        // The estimate is 3 m off from the second point on but moves exactly
        // like the truth afterwards: RTE over 2 steps sees only the pair
        // that straddles the jump.
        let truth: Vec<[f64; 3]> = (0..4).map(|i| [i as f64, 0.0, 0.0]).collect();
        let mut estimated = truth.clone();
        for point in &mut estimated[1..] {
            point[2] += 3.0;
        }
        let t = trajectory(estimated, truth);
        // Pairs (0,2) off by 3, (1,3) off by 0: sqrt(9 / 2).
        assert!((relative_trajectory_error(&t, 2).unwrap() - 4.5f64.sqrt()).abs() < 1e-15);
        assert!((absolute_trajectory_error(&t) - (27.0f64 / 4.0).sqrt()).abs() < 1e-15);
    }

    #[test]
    fn steps_spanning_rounds_to_the_closest_span() {
        // W = 10 at 200 Hz: a step is 9 samples = 45 ms.
        assert_eq!(steps_spanning(5.0, 0.045), 111);
        assert_eq!(steps_spanning(1.0, 0.045), 22);
        assert_eq!(steps_spanning(0.01, 0.045), 1);
    }
}
