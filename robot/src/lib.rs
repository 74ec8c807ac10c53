//! The robot side of `formation`: what a wheeled robot is and what it says.
//!
//! Owns the angle convention ([`angle`]), exact unicycle kinematics and the
//! follower's marker ([`kinematics`]), the omnidirectional camera geometry
//! ([`camera`]), the per-robot state machine that turns camera frames and commands
//! into view-angles and wheel reports ([`agent`]), and the wire contract shared by
//! every agent: message types ([`msg`]), key expressions ([`keys`]) and the
//! versioned codec ([`codec`]), and the decoder properties the fuzz targets
//! check ([`fuzz`]). Nothing here does IO or reads a clock.

pub mod agent;
pub mod angle;
pub mod camera;
pub mod codec;
pub mod fuzz;
pub mod keys;
pub mod kinematics;
pub mod msg;

pub use angle::wrap;
pub use camera::Polar;
pub use kinematics::{Limits, Pose, Twist};
pub use msg::{RobotId, Tick};
