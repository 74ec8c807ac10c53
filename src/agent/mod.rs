//! The agents: thin tokio shells that move messages between Zenoh and the state
//! machines of `robot/`, `leader/` and `sim/`, plus the monitor that `formation
//! run` uses to collect the results. No math lives here: every number comes from
//! the same state machines the offline simulator runs.

pub mod bus;
pub mod driver;
pub mod leader;
pub mod monitor;
pub mod netem;
pub mod robot;
pub mod sim;

use clap::ValueEnum;

/// How the fleet's time advances.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum ClockMode {
    /// Tick k+1 only when every robot answered tick k (or a deadline passed):
    /// deterministic, as fast as the machine allows.
    #[default]
    Lockstep,
    /// Wall-clock ticks at Tc; commands apply when they arrive.
    Realtime,
}
