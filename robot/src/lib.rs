//! The robot side of `formation`: what a wheeled robot is and does.
//!
//! Owns exact unicycle kinematics, velocity limits and the follower's marker
//! ([`kinematics`]), the omnidirectional camera geometry and the polar state as
//! geometry ([`camera`]), the per-robot state machine that turns camera frames
//! and commands into view-angles and wheel reports ([`agent`]), the robot's
//! node: its whole protocol, sans IO ([`node`]), with its command link
//! ([`link`]) and the seeded draws of injected impairments ([`netem`]), and the
//! safety filter that keeps its commands clear of its neighbours ([`safety`]). The
//! values and messages it works on are the wire crate's. Nothing here does IO
//! or reads a clock.
#![warn(missing_docs)]

pub mod agent;
pub mod camera;
pub mod kinematics;
pub mod link;
pub mod netem;
pub mod node;
pub mod safety;

pub use camera::PolarGeometry;
pub use formation_wire::{Polar, Pose, RobotId, Tick, Twist, wrap};
pub use kinematics::{Limits, Unicycle};
