//! The wire contract of `formation`: what crosses between crates and agents.
//!
//! Owns the conventions of docs/method.md §1 that every message relies on: the angle
//! wrap ([`angle`]) and the plain values poses, velocities and polar states are
//! made of ([`geometry`]); the messages, one type per key ([`msg`]), whose lists reuse their buffers ([`pool`]); every key
//! expression, built and parsed in one place ([`keys`]); the versioned codec
//! ([`codec`]); the vocabulary every sans-IO node speaks: inputs, outputs,
//! payloads by key, drop reasons ([`protocol`]); the latency histograms nodes
//! report, whose size does not grow with the run ([`latency`]); the fleet as ROS 2 sees it
//! over rmw_zenoh ([`ros2`]); many nodes driven as one
//! ([`nodeset`]); the formation tree of leader-follower pairs ([`tree`]); and the decoder properties the
//! fuzz targets check ([`fuzz`]). No IO, no clock, no math beyond the wrap.
#![warn(missing_docs)]

pub mod angle;
pub mod codec;
pub mod fuzz;
pub mod geometry;
pub mod keys;
pub mod latency;
pub mod msg;
pub mod nodeset;
pub mod pool;
pub mod protocol;
pub mod ros2;
pub mod tree;

pub use angle::wrap;
pub use geometry::{Polar, Pose, Twist};
pub use msg::{RobotId, Tick};
