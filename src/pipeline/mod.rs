//! Orchestration: each command wires the stages together in the one direction
//! data flows (ingest -> log -> dataset -> models/train -> eval -> results ->
//! study): it takes the locks, reads, calls the stage and writes what it
//! gives. The CLI in main.rs only parses flags and calls these.

pub mod ablate;
pub mod convert;
pub mod crosseval;
pub mod demo;
pub mod evaluate;
pub mod export;
pub mod odometry;
pub mod prune;
pub mod study_report;
pub mod train;
