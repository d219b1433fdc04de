//! Fusion stage: odometry without ground truth after the first state. An
//! error-state EKF ([`ekf`]) propagates on the IMU and takes each learned
//! body-frame velocity as a measurement; [`run`] drives it over a recording
//! ([`run::start_of`], then [`run::run_from`]), feeding the network the
//! filter's own attitude.

pub mod ekf;
pub mod measurement;
pub mod run;

pub use ekf::ImuNoiseModel;
pub use run::{
    AttitudeHistory, FilterInit, FusedRun, FusionSettings, GyroBiasStart, GyroInput, HeldGyroBias,
    KnownStart, StartMeasurement, StillStart, VelocityMeasurement, VelocityNoise,
};

use crate::models::ModelKind;

/// What the filter fuses with the IMU: a model's body velocity, or nothing
/// (pure strapdown in the same filter, the baseline a fused model must beat).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Fused {
    Model(ModelKind),
    ImuOnly,
}

impl Fused {
    /// Every model fused, in `ModelKind::ALL`'s order, then the IMU alone.
    pub const ALL: [Fused; ModelKind::ALL.len() + 1] = {
        let mut all = [Fused::ImuOnly; ModelKind::ALL.len() + 1];
        let mut k = 0;
        while k < ModelKind::ALL.len() {
            all[k] = Fused::Model(ModelKind::ALL[k]);
            k += 1;
        }
        all
    };

    /// The name in summaries, tables, exported file names and topics.
    pub fn name(self) -> &'static str {
        match self {
            Fused::Model(kind) => kind.fused_name(),
            Fused::ImuOnly => "imu_ekf",
        }
    }

    /// The model whose velocity it fuses, if any.
    pub fn model(self) -> Option<ModelKind> {
        match self {
            Fused::Model(kind) => Some(kind),
            Fused::ImuOnly => None,
        }
    }
}

crate::named::spelled_by_name!(Fused, "fused predictor");
