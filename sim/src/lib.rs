//! The world of `formation` and the offline simulator.
//!
//! Owns ground truth and the seeded noise streams ([`world`], [`rng`]), the
//! scenarios ([`scenario`]), the in-process lockstep runner that wires the same
//! robot and leader state machines the agents run ([`runner`]), the metrics of
//! SPEC.md §7 ([`metrics`]) and their reports: JSON, table and CSV ([`report`]),
//! and what the scenario fuzz target checks ([`fuzz`]).

pub mod fuzz;
pub mod link;
pub mod metrics;
pub mod netem;
pub mod report;
pub mod rng;
pub mod runner;
pub mod scenario;
pub mod study;
pub mod world;

pub use metrics::{FollowerMetrics, Pair, RunMetrics};
pub use report::{Report, run_batch, write_csv};
pub use runner::{Lockstep, Sample, Trace, run};
pub use scenario::{Scenario, ScenarioError};
