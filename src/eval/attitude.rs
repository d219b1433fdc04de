//! How far an estimated attitude is from the truth, split the way filter
//! people read it: roll and pitch (the tilt, observable through gravity) and
//! yaw (unobservable from an IMU and a body velocity, so it drifts).

use super::LineFit;
use anyhow::{ensure, Context, Result};
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// The attitude errors of one estimate over a sequence.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AttitudeMetrics {
    /// RMS of the tilt error: the angle between the estimated and the true
    /// "up" seen from the IMU \[deg\].
    pub roll_pitch_rmse_deg: f64,
    /// RMS of the heading error \[deg\].
    pub yaw_rmse_deg: f64,
    /// Least-squares slope of the (unwrapped) heading error over time \[deg/min\].
    pub yaw_drift_deg_per_min: f64,
    /// RMS of the whole rotation error's angle (evo's APE on rotation angle,
    /// unaligned), the figure TinyGC-Net reports \[deg\]; absent in
    /// files of older kanodos.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub orientation_rmse_deg: Option<f64>,
}

impl AttitudeMetrics {
    /// The field-wise mean of several runs.
    pub fn mean(runs: &[AttitudeMetrics]) -> AttitudeMetrics {
        let n = runs.len().max(1) as f64;
        let avg = |pick: fn(&AttitudeMetrics) -> f64| runs.iter().map(pick).sum::<f64>() / n;
        AttitudeMetrics {
            roll_pitch_rmse_deg: avg(|m| m.roll_pitch_rmse_deg),
            yaw_rmse_deg: avg(|m| m.yaw_rmse_deg),
            yaw_drift_deg_per_min: avg(|m| m.yaw_drift_deg_per_min),
            orientation_rmse_deg: runs
                .iter()
                .map(|m| m.orientation_rmse_deg)
                .sum::<Option<f64>>()
                .map(|total| total / n),
        }
    }
}

/// RMS over samples of the angle of `estimatedᵢ · truthᵢ⁻¹` \[deg\] (both
/// IMU to world, paired by index).
pub fn orientation_rmse_deg(estimated: &[UnitQuaternion<f64>], truth: &[UnitQuaternion<f64>]) -> f64 {
    let n = estimated.len().min(truth.len()).max(1) as f64;
    let sum: f64 = estimated.iter().zip(truth).map(|(e, t)| e.angle_to(t).to_degrees().powi(2)).sum();
    (sum / n).sqrt()
}

/// The tilt and heading errors \[deg\] of `estimated` against `truth` (both
/// IMU to world). The heading error is the twist about world z of
/// `estimated · truthᵀ`, in (-180, 180].
pub fn attitude_error_deg(estimated: &UnitQuaternion<f64>, truth: &UnitQuaternion<f64>) -> [f64; 2] {
    let up = Vector3::z();
    let tilt = (estimated.inverse() * up).angle(&(truth.inverse() * up));
    let world_error = estimated * truth.inverse();
    let q = world_error.quaternion();
    let yaw = 2.0 * q.k.atan2(q.w);
    let wrapped = if yaw > std::f64::consts::PI {
        yaw - std::f64::consts::TAU
    } else if yaw <= -std::f64::consts::PI {
        yaw + std::f64::consts::TAU
    } else {
        yaw
    };
    [tilt.to_degrees(), wrapped.to_degrees()]
}

/// The metrics of per-sample `[tilt, yaw]` errors \[deg\] at `t_ns`.
pub fn attitude_metrics(t_ns: &[i64], errors: &[[f64; 2]]) -> Result<AttitudeMetrics> {
    ensure!(
        t_ns.len() == errors.len() && errors.len() >= 2,
        "{} attitude errors for {} times (at least 2 needed)",
        errors.len(),
        t_ns.len()
    );
    let n = errors.len() as f64;
    let rms = |pick: fn(&[f64; 2]) -> f64| (errors.iter().map(|e| pick(e).powi(2)).sum::<f64>() / n).sqrt();
    // Unwrapped, so a heading error crossing ±180° keeps its slope.
    let mut unwrapped = Vec::with_capacity(errors.len());
    let mut offset = 0.0;
    for (i, e) in errors.iter().enumerate() {
        if i > 0 {
            let step = e[1] - errors[i - 1][1];
            if step > 180.0 {
                offset -= 360.0;
            } else if step < -180.0 {
                offset += 360.0;
            }
        }
        unwrapped.push(e[1] + offset);
    }
    let minutes: Vec<f64> = t_ns.iter().map(|&t| (t - t_ns[0]) as f64 / 60e9).collect();
    let drift = LineFit::of(&minutes, &unwrapped).context("attitude errors all at one time")?;
    Ok(AttitudeMetrics {
        roll_pitch_rmse_deg: rms(|e| e[0]),
        yaw_rmse_deg: rms(|e| e[1]),
        yaw_drift_deg_per_min: drift.slope,
        orientation_rmse_deg: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tilt_and_heading_errors_are_separated() {
        let truth = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.7);
        // A pure heading error of 5 degrees about world z.
        let yawed = UnitQuaternion::from_euler_angles(0.0, 0.0, 5f64.to_radians()) * truth;
        let [tilt, yaw] = attitude_error_deg(&yawed, &truth);
        assert!(tilt.abs() < 1e-9 && (yaw - 5.0).abs() < 1e-9, "{tilt} {yaw}");
        // A pure tilt of 2 degrees about a world-horizontal axis.
        let tilted = UnitQuaternion::from_euler_angles(2f64.to_radians(), 0.0, 0.0) * truth;
        let [tilt, yaw] = attitude_error_deg(&tilted, &truth);
        assert!((tilt - 2.0).abs() < 1e-9, "{tilt}");
        assert!(yaw.abs() < 0.1, "{yaw}");
        // Wrapped into (-180, 180].
        let behind = UnitQuaternion::from_euler_angles(0.0, 0.0, 190f64.to_radians()) * truth;
        assert!((attitude_error_deg(&behind, &truth)[1] + 170.0).abs() < 1e-9);
    }

    #[test]
    fn metrics_are_rms_and_a_least_squares_slope_across_the_wrap() {
        // Heading error growing 100 deg per minute from 170: it wraps after 6 s.
        let t_ns: Vec<i64> = (0..61).map(|i| i * 1_000_000_000).collect();
        let errors: Vec<[f64; 2]> = t_ns
            .iter()
            .map(|&t| {
                let yaw = 170.0 + 100.0 * t as f64 / 60e9;
                [1.0, if yaw > 180.0 { yaw - 360.0 } else { yaw }]
            })
            .collect();
        let m = attitude_metrics(&t_ns, &errors).unwrap();
        assert!((m.roll_pitch_rmse_deg - 1.0).abs() < 1e-12);
        assert!((m.yaw_drift_deg_per_min - 100.0).abs() < 1e-9, "{m:?}");
        assert!(attitude_metrics(&t_ns[..1], &errors[..1]).is_err());
    }

    #[test]
    fn the_orientation_error_is_the_whole_rotations_angle() {
        let truth = [UnitQuaternion::from_euler_angles(0.1, -0.2, 0.7); 2];
        // 3 degrees about an arbitrary axis, then 4 about another: RMS 3.5355.
        let turn = |deg: f64, axis: Vector3<f64>| {
            UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), deg.to_radians())
        };
        let estimated =
            [turn(3.0, Vector3::new(1.0, 2.0, -0.5)) * truth[0], truth[1] * turn(4.0, Vector3::x())];
        let rms = orientation_rmse_deg(&estimated, &truth);
        assert!((rms - (12.5f64).sqrt()).abs() < 1e-9, "{rms}");
        assert_eq!(orientation_rmse_deg(&truth, &truth), 0.0);
    }
}
