//! The only crate that speaks Zenoh: sessions, typed publishers and subscribers
//! ([`bus`]), impairment rules ([`impair`]), the one driver that runs any node
//! ([`driver`]), the agents as wiring ([`sim`], [`leader`], [`robot`], [`host`]),
//! the listeners' intake ([`tap`]), the monitor, the watch, the ROS 2 face, least
//! privilege, the fleet orchestrator ([`fleet`]) and the hop trace ([`hops`]).
//! No protocol decision lives here: every one is a node's.
#![warn(missing_docs)]

pub mod bus;
pub mod driver;
pub mod error;
pub mod fleet;
pub mod fuzz;
pub mod hops;
pub mod host;
pub mod impair;
pub mod leader;
pub mod monitor;
pub mod robot;
pub mod ros2;
pub mod sched;
pub mod secure;
pub mod sim;
pub mod tap;
pub mod tools;
pub mod watch;

/// How the fleet's time advances.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ClockMode {
    /// Tick k+1 only when every robot answered tick k (or a deadline passed):
    /// deterministic, as fast as the machine allows.
    #[default]
    Lockstep,
    /// Wall-clock ticks at Tc; commands apply when they arrive.
    Realtime,
}
