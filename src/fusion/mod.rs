//! Fusion stage: odometry without ground truth after the first state. An
//! error-state EKF ([`ekf`]) propagates on the IMU and takes each learned
//! body-frame velocity as a measurement; [`run`] drives it over a recording,
//! feeding the network the filter's own attitude.

pub mod ekf;
pub mod run;

pub use ekf::ImuNoiseModel;
pub use run::{run, AttitudeHistory, FilterInit, FusedRun, FusionSettings, StillStart};
