//! The world of `formation` and the offline simulator: ground truth and its
//! noise, scenarios and their names, the sim's node and each node's plan, the
//! nodes on an in-process bus, a run's trace, its metrics and reports, and the
//! studies; see each module's own line.
#![warn(missing_docs)]

pub mod assembly;
pub mod formations;
pub mod fuzz;
pub mod goals;
pub mod metrics;
pub mod node;
pub mod offline;
pub mod plan;
pub mod registry;
pub mod rejoin;
pub mod report;
pub mod rng;
pub mod safety_study;
pub mod scenario;
pub mod study;
pub mod trace;
pub mod world;
