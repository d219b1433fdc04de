//! kanodo: EuRoC MAV recordings into MCAP, compact inertial-odometry models
//! (MLP and KAN) trained and evaluated in Rust, and the results written back
//! into the same MCAP for Foxglove and Rerun.
//!
//! Data flows one way through the modules:
//! `ingest` (EuRoC zip/folder) -> `recording` (typed streams) -> `log` (MCAP)
//! -> `dataset` (windows) -> `models` + `train` -> `eval` -> `log::annotate`
//! and `report`.

pub mod fixtures;
pub mod interrupt;
pub mod recording;
pub mod dataset;
pub mod models;
pub mod train;
pub mod bench;
