//! The world of `formation` and the offline simulator.
//!
//! Owns ground truth and the seeded noise streams ([`world`], [`rng`]), the
//! scenarios ([`scenario`]) and the built-in formations of any size
//! ([`formations`]), the sim's node: the world's protocol, sans IO, and
//! the configuration of every node of a run ([`node`]), the offline simulator:
//! the same nodes the agents run, on an in-process bus ([`offline`]), the metrics of
//! docs/method.md §7 ([`metrics`]) and their reports: JSON, table and CSV ([`report`]),
//! a follower killed and restarted ([`rejoin`]), robots with goals of their own
//! ([`goals`]), the filter and the governor on and off ([`safety_study`]), and what the scenario fuzz target checks ([`fuzz`]).
#![warn(missing_docs)]

pub mod formations;
pub mod fuzz;
pub mod goals;
pub mod metrics;
pub mod node;
pub mod offline;
pub mod rejoin;
pub mod report;
pub mod rng;
pub mod safety_study;
pub mod scenario;
pub mod study;
pub mod world;

pub use metrics::{FollowerMetrics, FollowerSums, GuardCounts, Pair, RunMetrics};
pub use node::{SimNode, SimNodeConfig, SimStats};
pub use offline::{OfflineBus, Sample, TickRecord, Trace, run, run_hung, run_metrics};
pub use report::{Report, run_batch, write_csv};
pub use scenario::{Scenario, ScenarioError};
