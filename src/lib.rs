//! kanodo: EuRoC MAV recordings into MCAP, compact inertial-odometry models
//! (MLP and KAN) trained and evaluated in Rust, and the results written back
//! into the same MCAP for Foxglove and Rerun.
//!
//! Data flows one way through the stage modules:
//! `ingest` (EuRoC zip/folder) -> `recording` (typed streams) -> `log` (MCAP)
//! -> `dataset` (windows) -> `models` + `train` (predictions) -> `fusion`
//! (the EKF fusing the IMU with a model's velocity) -> `eval` (results as
//! plain values) -> `results` (the typed layout: annotations
//! through `log::annotate`, and the summary) -> `study` (a recording's
//! windows, baselines, seeds and summary assembled, before anything is
//! written; it reads the many recordings and model files of training
//! commands itself, one at a time). `pipeline` wires them together for each command: locks,
//! reading, the stage, writing; `main.rs` only parses flags.

// The stages, in data-flow order.
pub mod dataset;
pub mod eval;
pub mod fusion;
pub mod ingest;
pub mod log;
pub mod models;
pub mod plots;
pub mod recording;
pub mod results;
pub mod study;
pub mod train;

// Orchestration and the small shared services it uses.
pub mod atomic;
pub mod bench;
pub mod fixtures;
pub mod interrupt;
mod named;
pub mod pipeline;
pub mod progress;
pub mod protocol;
#[cfg(test)]
mod schema_check;
