//! The leader side of `formation`: everything the leader computes, as pure,
//! synchronous state machines with plain inputs and outputs.
//!
//! Owns the polar model and its discretisation ([`model`]), the per-follower EKF
//! ([`ekf`]), the observability index ([`observability`]), the standard and active
//! control laws ([`control`]), the observability-optimal active law's planner
//! ([`gramian`]), a rejoin's reference governor ([`governor`]), the barrier that keeps them inside limited views ([`barrier`]), the switching supervisor ([`supervisor`]), the
//! leader's own velocity profile ([`profile`]) and the leader state machine that
//! turns the view-angles of tick k into the commands of tick k ([`leader`]),
//! and the leader's node: which views make a tick, deadlines, drops, presence
//! and the end of a run, sans IO ([`node`]). No IO, no clock reads, no random
//! numbers of its own (injected impairments come as seeded streams).
#![warn(missing_docs)]

pub mod barrier;
pub mod control;
pub mod ekf;
pub mod governor;
pub mod gramian;
pub mod leader;
pub mod model;
pub mod node;
pub mod observability;
pub mod profile;
pub mod supervisor;

pub use control::{ActiveSignal, Gains, Shape};
pub use ekf::{Ekf, EkfConfig, EkfError, ProcessNoise};
pub use gramian::GramianConfig;
pub use leader::{ControllerKind, FollowerConfig, Leader, LeaderConfig, LeaderOutput};
pub use node::{LeaderNode, LeaderNodeConfig};
pub use profile::{Profile, Segment};
pub use supervisor::{Supervisor, SwitchRule};
