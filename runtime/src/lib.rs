//! The runtime of `formation`: the only crate that speaks Zenoh.
//!
//! Owns the session configuration, publishers and subscribers, decoding with
//! every bad sample counted by reason, and liveliness tokens ([`bus`]); the
//! injected impairments' flags and rules ([`netem`]); the one driver that runs
//! any sans-IO node of the role crates on a session ([`driver`]); the agents,
//! which are wiring: a node's configuration from the scenario, then the driver
//! ([`sim`], [`leader`], [`robot`], and all of them on one session: [`host`]);
//! the live Foxglove view of what a session hears ([`view`]); the fleet in a
//! ROS 2 graph over rmw_zenoh ([`ros2`]); the
//! least-privilege router configuration and credentials of a fleet ([`secure`]);
//! and the monitor that collects a run's truth
//! and estimates into the offline simulator's trace ([`monitor`]); the one
//! fleet orchestrator, agents as tasks or child processes ([`fleet`]); the
//! typed errors of everything under the orchestrator ([`error`]); and
//! what the fuzz targets check on what it parses ([`fuzz`]); and what the
//! command line's tools do on Zenoh besides a fleet: key filters, a replay,
//! Zenoh's own latency ([`tools`]); the one bounded, counted intake of
//! whoever only listens: the recorder, the view, the monitor, the ROS 2
//! face ([`tap`]); the
//! scheduling class of a realtime agent ([`sched`]); the hop trace of this
//! process's drivers and where a lockstep tick's time goes by it ([`trace`]). No protocol
//! decision lives here: every one is a node's.
#![warn(missing_docs)]

pub mod bus;
pub mod driver;
pub mod error;
pub mod fleet;
pub mod fuzz;
pub mod host;
pub mod leader;
pub mod monitor;
pub mod netem;
pub mod robot;
pub mod ros2;
pub mod sched;
pub mod secure;
pub mod sim;
pub mod tap;
pub mod tools;
pub mod trace;
pub mod view;

use clap::ValueEnum;

/// How the fleet's time advances.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum ClockMode {
    /// Tick k+1 only when every robot answered tick k (or a deadline passed):
    /// deterministic, as fast as the machine allows.
    #[default]
    Lockstep,
    /// Wall-clock ticks at Tc; commands apply when they arrive.
    Realtime,
}

/// Lockstep: each robot's injected view impairment (index = robot id), which
/// the sim and the leader nodes apply in simulation time; none in realtime,
/// where the driver applies every impairment on the wall clock.
fn lockstep_view_nets(
    bus: &bus::Bus,
    robots: usize,
    clock: ClockMode,
) -> Vec<Option<formation_robot::netem::NetChannel>> {
    if clock == ClockMode::Realtime {
        return Vec::new();
    }
    (0..robots as formation_wire::RobotId)
        .map(|id| {
            bus.net
                .channel(&formation_wire::keys::Key::View(id).relative())
        })
        .collect()
}
