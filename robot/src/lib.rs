//! The robot side of `formation`: what a wheeled robot is and what it says.
//!
//! Owns the angle convention ([`angle`]), exact unicycle kinematics and the
//! follower's marker ([`kinematics`]), the omnidirectional camera geometry
//! ([`camera`]), the per-robot state machine that turns camera frames and commands
//! into view-angles and wheel reports ([`agent`]), the robot's node: its whole
//! protocol, sans IO ([`node`]), with its command link ([`link`]) and the seeded
//! draws of injected impairments ([`netem`]); and the wire contract shared by
//! every agent: message types ([`msg`]), key expressions ([`keys`]), the
//! versioned codec ([`codec`]), the vocabulary every node speaks
//! ([`protocol`]) and the decoder properties the fuzz targets check
//! ([`fuzz`]). Nothing here does IO or reads a clock.

pub mod agent;
pub mod angle;
pub mod camera;
pub mod codec;
pub mod fuzz;
pub mod keys;
pub mod kinematics;
pub mod link;
pub mod msg;
pub mod netem;
pub mod node;
pub mod protocol;

pub use angle::wrap;
pub use camera::Polar;
pub use kinematics::{Limits, Pose, Twist};
pub use msg::{RobotId, Tick};
